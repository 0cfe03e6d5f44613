"""``irmap simulate``: the virtual robot on a pseudo-terminal, a TCP port or into a log.

``--pty`` prints the pseudo-terminal's path on stdout (and keeps ``--link``
pointing at it); ``--tcp PORT`` prints the ``socket://`` URL; both run until
Ctrl-C. ``--log FILE`` runs the robot in-process, faster than real time, and
records what a host connected to it would have recorded: every line received
with its host time, every command sent (``TX``) and the host events of a
calibration run (``EV``). See ``docs/simulator.md``.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
from dataclasses import dataclass

from irmap_gui.commands.outputs import add_overwrite_argument, check_output_file, spare_name
from irmap_gui.commands.progress import Progress
from irmap_gui.device import protocol
from irmap_gui.device.simulator import STEP_MS, VirtualRobot
from irmap_gui.device.virtual_port import parse_speed, start_pty, start_tcp
from irmap_gui.device.world import World
from irmap_gui.errors import EXIT_OK, UserError

#: Scanners the virtual robot can carry.
SENSORS = ("pb9-01", "urg-04lx")
#: Host clock of simulated recordings at device time 0: 2026-01-01T00:00:00Z.
#: A fixed epoch keeps the sample logs byte-for-byte reproducible.
SIM_EPOCH_S = 1767225600.0
#: Serial line speed the recorded host times assume (bytes leave at baud/10 per second).
SIM_BAUD = 115200
#: Delay from the last byte on the wire to the host's read (USB-serial latency), s.
SIM_HOST_LATENCY_S = 0.001
#: How long a calibration run waits after moving the plate before a station begins (s).
PLATE_SETTLE_S = 0.5


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="run the virtual robot (KOMA with a PB9-01) on a pty, a TCP port, or into a log",
        description="Run the virtual robot in a floorplan world. It streams $ID, $ODO and $SCAN "
                    "frames from the start and obeys the host's commands.",
    )
    p.add_argument("--world", default="lecture_room", metavar="NAME|FILE",
                   help="bundled world name or world file (default: lecture_room)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal; prints its path")
    where.add_argument("--tcp", type=int, metavar="PORT",
                       help="serve on 127.0.0.1:PORT (0 = any free port); prints the socket:// URL")
    where.add_argument("--log", metavar="FILE", help="record a run into a new .irlog file, faster than real time")
    p.add_argument("--link", metavar="PATH", help="with --pty: keep a symlink at PATH pointing to the pty")
    p.add_argument("--sensor", default="pb9-01", choices=SENSORS,
                   help="the scanner: pb9-01 (the robot's own protocol, default) or urg-04lx "
                        "(a Hokuyo URG-04LX speaking SCIP 2.0, with --pty; or, with --log and "
                        "--calibration, the calibration rig's robot carrying a URG-04LX)")
    p.add_argument("--odom-link", metavar="PATH",
                   help="with --sensor urg-04lx: serve the robot's odometry ($ODO frames) on a "
                        "second pty and keep a symlink at PATH pointing to it")
    p.add_argument("--scip1", action="store_true",
                   help="with --sensor urg-04lx: start in SCIP 1.1, like older firmware "
                        "(the host switches it with SCIP2.0)")
    p.add_argument("--speed", default=None, metavar="X|max",
                   help="device seconds per wall-clock second, or 'max' (default: 1 on --pty/--tcp)")
    p.add_argument("--seed", type=int, default=0, help="seed of all randomness (default 0)")
    p.add_argument("--scans", type=int, metavar="N",
                   help="with --log: scans to record (default: the world's 'scans', else 635)")
    p.add_argument("--calibration", metavar="START:STOP:STEP",
                   help="with --log in a world with a plate: a calibration run with plate stations "
                        "START, START+STEP, ... STOP cm (e.g. 10:300:10)")
    p.add_argument("--per-station", type=int, default=200, metavar="N",
                   help="scans per calibration station (default 200)")
    p.add_argument("--odometry-noise", type=float, metavar="X",
                   help="relative std of each wheel's measured travel per step (default: the world's, 0)")
    p.add_argument("--odom-scale", type=float, metavar="FRACTION",
                   help="odometry distance scale error: 0.02 = odometry reads 2%% long (default: the world's, 0)")
    p.add_argument("--odom-drift", type=float, metavar="DEG_PER_M",
                   help="odometry heading error per metre travelled, counter-clockwise positive "
                        "(default: the world's, 0)")
    p.add_argument("--odom-slip", type=float, metavar="PER_S",
                   help="wheel slips per second of turning (default: the world's, 0)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="with --pty/--tcp: stop after S wall-clock seconds")
    add_overwrite_argument(p, "an existing --log file")
    p.add_argument("--quiet", action="store_true", help="no progress or status on stderr")
    p.set_defaults(func=run)


def _load_world(args) -> World:
    try:
        world = World.load(args.world)
    except FileNotFoundError as exc:
        raise UserError(str(exc).strip("'\"")) from None
    if args.odometry_noise is not None:
        if not (0.0 <= args.odometry_noise <= 0.5):
            raise UserError(f"--odometry-noise must be within 0-0.5, got {args.odometry_noise}")
        robot = dict(world.robot, odometry_noise=float(args.odometry_noise))
        world = World(**{**world.__dict__, "robot": robot})
    return _odometry_options(args, world)


def _odometry_options(args, world: World) -> World:
    """The world with ``--odom-scale``, ``--odom-drift`` and ``--odom-slip`` applied to its robot."""
    robot = dict(world.robot)
    for opt, key, lo, hi in (("odom_scale", "odometry_scale", -0.5, 0.5),
                             ("odom_drift", "odometry_drift_deg_per_m", -90.0, 90.0),
                             ("odom_slip", "odometry_slip_per_s", 0.0, 100.0)):
        value = getattr(args, opt, None)
        if value is None:
            continue
        if not (lo <= value <= hi):
            raise UserError(f"--{opt.replace('_', '-')} must be within {lo:g}-{hi:g}, got {value}")
        robot[key] = float(value)
    return World(**{**world.__dict__, "robot": robot}) if robot != world.robot else world


def parse_stations(text: str) -> list[float]:
    """``"10:300:10"`` -> [10, 20, ..., 300] (cm)."""
    parts = text.split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        start, stop, step = (float(v) for v in parts)
    except ValueError:
        raise UserError(f"--calibration must be START:STOP:STEP in cm, e.g. 10:300:10, got {text!r}") from None
    if not (step > 0 and 1.0 <= start <= stop <= 1000.0):
        raise UserError(f"--calibration {text!r}: need 1 <= START <= STOP <= 1000 and STEP > 0")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    return [round(start + i * step, 6) for i in range(n)]


def run(args) -> int:
    world = _load_world(args)
    if args.link and not args.pty:
        raise UserError("--link goes with --pty")
    if args.sensor == "urg-04lx" and not (args.pty or (args.log is not None and args.calibration)):
        raise UserError("--sensor urg-04lx goes with --pty (the virtual URG serves a pty) or with "
                        "--log and --calibration (a calibration run of a URG-04LX on the rig)")
    if (args.odom_link or args.scip1) and args.sensor != "urg-04lx":
        raise UserError("--odom-link and --scip1 go with --sensor urg-04lx")
    if args.log is not None:
        target = check_output_file("--log", args.log, args.overwrite)
        if args.duration is not None:
            raise UserError("--duration goes with --pty or --tcp; a log run records --scans")
        if args.speed not in (None, "max"):
            raise UserError("--log runs as fast as possible; --speed does not apply")
        if args.calibration:
            if world.plate is None:
                raise UserError(f"world {world.name!r} has no calibration plate; use --world calibration_rig")
            if args.per_station <= 0:
                raise UserError(f"--per-station must be positive, got {args.per_station}")
            stations = parse_stations(args.calibration)
        else:
            scans = args.scans if args.scans is not None else (world.scans or 635)
            if scans <= 0:
                raise UserError(f"--scans must be positive, got {scans}")
        # an existing log is replaced only by a whole new one
        write_to = spare_name(target) if target.exists() else target
        try:
            if args.calibration:
                n = record_calibration_run(write_to, world, stations, args.per_station,
                                           seed=args.seed, quiet=args.quiet,
                                           spec=_sensor_spec(args.sensor))
            else:
                n = record_path_run(write_to, world, scans, seed=args.seed, quiet=args.quiet,
                                    truth_for=target)
            if write_to != target:
                os.replace(write_to, target)
        finally:
            if write_to != target:
                write_to.unlink(missing_ok=True)
        if not args.quiet:
            print(f"recorded {n} scans of world {world.name} to {args.log}", file=sys.stderr)
        return EXIT_OK
    if args.scans is not None or args.calibration:
        raise UserError("--scans and --calibration go with --log")
    if args.duration is not None and not (args.duration > 0):
        raise UserError(f"--duration must be a positive number of seconds, got {args.duration}")
    try:
        speed = parse_speed(args.speed if args.speed is not None else 1.0)
    except ValueError as exc:
        raise UserError(f"--speed: {exc}") from None
    return _serve(args, world, "max" if speed is None else speed)


def _serve(args, world: World, speed) -> int:
    try:
        if args.pty and args.sensor == "urg-04lx":
            from irmap_gui.device import virtual_urg

            handle = virtual_urg.start_pty(world, seed=args.seed, speed=speed, link=args.link,
                                           odom_link=args.odom_link, scip1=args.scip1)
            where = handle.path
        elif args.pty:
            handle = start_pty(world, seed=args.seed, speed=speed, link=args.link)
            where = handle.path
        else:
            if not (0 <= args.tcp <= 65535):
                raise UserError(f"--tcp port must be within 0-65535, got {args.tcp}")
            handle = start_tcp(world, port=args.tcp, seed=args.seed, speed=speed)
            where = handle.url
    except OSError as exc:
        raise UserError(f"cannot start the virtual robot: {exc}") from None
    print(where, flush=True)
    odom_path = getattr(handle, "odom_path", None)
    if odom_path is not None:
        print(odom_path, flush=True)  # the second line: the odometry port
    if not args.quiet:
        extra = f" (link {args.link})" if args.link else ""
        what = "virtual URG-04LX (SCIP 2.0)" if args.sensor == "urg-04lx" else "virtual robot"
        if odom_path is not None:
            extra += f", odometry at {odom_path}" + (f" (link {args.odom_link})"
                                                     if args.odom_link else "")
        print(f"{what} in world {world.name} at {where}{extra}, speed {speed}; "
              "Ctrl-C to stop", file=sys.stderr, flush=True)
    done = threading.Event()
    old = signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        deadline = args.duration
        waited = 0.0
        while not done.is_set() and handle.running:
            done.wait(0.2)
            waited += 0.2
            if deadline is not None and waited >= deadline:
                break
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        handle.stop()
    if handle.error is not None:
        raise UserError(f"virtual robot stopped: {handle.error}")
    return EXIT_OK


# --------------------------------------------------------------------------
# recorded runs (the sample logs)
# --------------------------------------------------------------------------
@dataclass
class _HostSide:
    """A simulated host on the robot's serial line, recording into an irlog.

    ``recorder`` is the :class:`irmap_gui.store.recorder.Recorder` every
    recording goes through, so the file is what ``irmap record`` or the
    application would have written.

    Host times are made from the device clock: a line is received when its
    last byte has crossed the 115200-baud line (bytes queue behind each
    other) plus a small fixed latency. Deterministic, so the same seed gives
    the same file.
    """

    robot: VirtualRobot
    recorder: object
    line_free_s: float = 0.0
    scans: int = 0

    def __post_init__(self):
        self.decoder = protocol.FrameDecoder()
        self._byte_s = 10.0 / SIM_BAUD

    def host_time(self) -> float:
        # the host's "now", never before a line it has already received
        return SIM_EPOCH_S + max(self.robot.t_s, self.line_free_s) + SIM_HOST_LATENCY_S

    def step(self) -> int:
        """Advance the robot one physics step and record what it sent; scans received."""
        data = self.robot.advance(STEP_MS / 1000.0)
        got = 0
        if data:
            start = max(self.line_free_s, self.robot.t_s)
            pos = 0
            while pos < len(data):
                nl = data.find(b"\n", pos)
                end = len(data) if nl < 0 else nl + 1
                start += (end - pos) * self._byte_s
                # line by line: each line has the time its last byte arrived
                self.recorder.rx(data[pos:end], SIM_EPOCH_S + start + SIM_HOST_LATENCY_S)
                pos = end
            self.line_free_s = start
            got = sum(1 for f in self.decoder.feed(data) if isinstance(f, protocol.ScanFrame))
            self.scans += got
        return got

    def send(self, line: bytes) -> None:
        self.recorder.tx(line, self.host_time())
        self.robot.handle(line)

    def event(self, name: str, **fields) -> None:
        self.recorder.event(name, self.host_time(), **fields)

    def wait(self, seconds: float) -> None:
        for _ in range(int(round(seconds * 1000 / STEP_MS))):
            self.step()

    def close(self, reason: str) -> None:
        self.recorder.end_of_reception(self.host_time())
        self.event("disconnected", reason=reason)


def _open_recorder(path, world: World, seed: int, overwrite: bool, extra: dict):
    from irmap_gui.store.recorder import Recorder

    meta = {
        "created_utc": "2026-01-01T00:00:00Z",  # the simulated clock's epoch, for reproducible files
        "port": "virtual",
        "baud": SIM_BAUD,
        "world": world.name,
        "seed": int(seed),
        "source": "irmap simulate (virtual robot)",
        **extra,
    }
    try:
        return Recorder(path, meta=meta, marker=False, overwrite=overwrite, make_folder=False)
    except FileExistsError as exc:
        raise UserError(f"{exc} (or pass --overwrite)") from None


def record_path_run(path, world: World, scans: int, seed: int = 0, overwrite: bool = False,
                    quiet: bool = True, truth_for=None) -> int:
    """Record the robot following its world's path until ``scans`` scans were received.

    With ``truth_for`` (the path the log will have), ``RUN.truth.npz`` beside
    it gets the true scan poses (:func:`irmap_gui.device.truth.save_run_truth`).

    Returns
    -------
    int
        Scans recorded.
    """
    robot = VirtualRobot(world, seed=seed)
    progress = Progress(scans, f"simulating {world.name}", quiet=quiet)
    with _open_recorder(path, world, seed, overwrite, {"scans": int(scans)}) as recorder:
        host = _HostSide(robot, recorder)
        host.event("connected", port="virtual")
        while host.scans < scans:
            if host.step():
                progress.update(host.scans)
            if robot.t_s > scans * 10.0:  # pragma: no cover - a robot that stopped scanning
                raise UserError("the virtual robot stopped sending scans")
        host.close("recording stopped")
    progress.close()
    if truth_for is not None:
        from irmap_gui.device.truth import save_run_truth

        save_run_truth(truth_for, world, robot)
    return host.scans


def _sensor_spec(name: str):
    from irmap_gui.core.sensors import load_sensor

    return load_sensor(name)


def record_calibration_run(path, world: World, stations_cm, per_station: int = 200, seed: int = 0,
                           overwrite: bool = False, quiet: bool = True, spec=None) -> int:
    """Record a calibration run on the rig: the plate at each station, ``per_station`` scans each.

    The host moves the plate (``$CMD,PLATE``), waits :data:`PLATE_SETTLE_S`,
    then marks the station with ``station_begin`` / ``station_end`` events
    around the next ``per_station`` scans (``docs/architecture.md``).

    ``spec``: the scanner on the rig's robot (None or the PB9-01: the paper's
    rig, the file as it always was). Another profile's scanner reads with
    its own range error
    (:func:`~irmap_gui.device.range_error.simulated_nonlinearity`), the plan
    names its centre beam and the header names the sensor, so that replay
    and ``irmap calibrate`` read the log with it.

    Returns
    -------
    int
        Scans recorded inside stations.
    """
    if world.plate is None:
        raise UserError(f"world {world.name!r} has no calibration plate")
    stations = [float(s) for s in stations_cm]
    plan = {"stations_cm": stations, "scans_per_station": int(per_station), "beams": "centre"}
    extra = {}
    if spec is None or spec.name == "pb9-01":
        robot = VirtualRobot(world, seed=seed, follow_path=False)
    else:
        from irmap_gui.device.range_error import simulated_nonlinearity
        from irmap_gui.store.readers.base import spec_to_dict

        robot = VirtualRobot(world, seed=seed, spec=spec, nonlinearity=simulated_nonlinearity(spec),
                             follow_path=False)
        if int(spec.centre_beam) != int(spec.n_beams) // 2:
            plan["centre_beam"] = int(spec.centre_beam)
        extra["sensor"] = spec_to_dict(spec)
    total = len(stations) * per_station
    progress = Progress(total, f"calibrating on {world.name}", quiet=quiet)
    done = 0
    with _open_recorder(path, world, seed, overwrite, {"calibration": plan, **extra}) as recorder:
        host = _HostSide(robot, recorder)
        host.event("connected", port="virtual")
        host.wait(0.2)
        host.event("calibration_begin", plan=plan)
        for index, true_cm in enumerate(stations):
            host.send(protocol.cmd_plate(int(round(true_cm * 10.0))))
            host.wait(PLATE_SETTLE_S)
            host.event("station_begin", index=index, true_cm=true_cm)
            start = host.scans
            while host.scans - start < per_station:
                host.step()
            host.event("station_end", index=index, accepted=True)
            done += per_station
            progress.update(done)
        host.event("calibration_end")
        host.wait(0.1)
        host.close("recording stopped")
    progress.close()
    return done
