"""The virtual calibration rig: a robot in front of a plate, run by a thread, without Qt.

The robot of the ``calibration_rig`` world stands still facing a plate,
carrying the scanner of the rig's sensor profile (``spec``): the PB9-01 by
the paper's nonlinearity, a URG-04LX by its own range error, any other by its
profile's noise alone (:func:`~irmap_gui.device.range_error.simulated_nonlinearity`).
:class:`VirtualRig` plays the host: for each station it sends
``$CMD,PLATE,<mm>``, waits for the ``$ACK``, then streams exactly ``n_scans``
scans (``$CMD,START`` … ``$CMD,STOP``). What the robot sends goes through the
same :class:`~irmap_gui.device.protocol.FrameDecoder` and
:class:`~irmap_gui.device.assembler.ScanAssembler` as live data and replay, so
the scans the rig hands out are the scans ``irmap calibrate`` finds in its
recording. Every byte in both directions and every host event goes to the
recording, in the order it happened.

The recording is opened by a function the caller gives (the store's
:class:`~irmap_gui.store.recorder.Recorder`, in practice), so this module
needs nothing above the device layer. The calibration wizard wraps the rig in
a Qt source (``ui/calibration_sources.py``).
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path
from typing import Callable, Protocol

from irmap_gui.core.spec import SensorSpec
from irmap_gui.device import protocol
from irmap_gui.device.assembler import ScanAssembler

#: Scan period an unpaced virtual rig asks for (the virtual scanner's shortest).
FAST_SCAN_PERIOD_MS = 20


class RigLog(Protocol):
    """What the rig records into (:class:`irmap_gui.store.recorder.Recorder` has it)."""

    def rx(self, data: bytes, host_t: float) -> None: ...

    def tx(self, line: bytes, host_t: float) -> None: ...

    def event(self, name: str, host_t: float | None = None, **fields) -> None: ...

    def close(self) -> None: ...


class RigFailure(Exception):
    """The rig cannot go on (the device refused or did not answer); the text says why."""


def _ignore(*_args) -> None:
    pass


class VirtualRig:
    """The virtual calibration rig, run by a thread of its own.

    The methods that steer it (:meth:`begin`, :meth:`place_plate`,
    :meth:`station_begin`, ...) never block: they queue a command the rig's
    thread carries out. Results come back through the callbacks, from that
    thread.

    Parameters
    ----------
    log_path : path-like
        The recording to create.
    open_log : callable ``(path) -> RigLog``
        Creates the recording, called in the rig's thread (raises
        ``OSError`` / ``ValueError`` when it cannot).
    on_scan : callable ``(Scan, take: int)``
        A scan of the take started by the ``take``-th :meth:`station_begin`.
    on_plate : callable ``(true_cm: float)``
        The plate now stands at this distance.
    on_failed : callable ``(text: str)``
        The rig stopped; the text says what and where.
    seed : int
        Seed of the virtual scanner's noise.
    world : str or World
        The rig's world (``calibration_rig``).
    time_factor : float or None
        None runs as fast as the computer allows; 1.0 is real time.
    scan_period_ms : int or None
        Scan period the rig asks for (``$CMD,RATE``). None keeps the
        device's own 160 ms. By default an unpaced rig asks for the virtual
        scanner's shortest period, 20 ms: the readings are the same, and the
        simulation does an eighth of the physics steps and odometry frames
        per scan, so a full 30 x 200 run takes seconds, not tens of seconds.
    robot_factory : callable ``(world, seed) -> VirtualRobot``, optional
        Builds the device (tests pass a robot with another nonlinearity).
    spec : SensorSpec
        The scanner on the robot (beam layout, range, eq. 1 noise; its range
        error from :func:`~irmap_gui.device.range_error.simulated_nonlinearity`),
        and the sensor its scans are assembled for. The calibration plan reads
        its centre beam (``spec.centre_beam``).
    """

    def __init__(self, log_path, open_log: Callable[[Path], RigLog], *,
                 on_scan: Callable = _ignore, on_plate: Callable = _ignore,
                 on_failed: Callable = _ignore, seed: int = 0, world="calibration_rig",
                 time_factor: float | None = None, scan_period_ms: int | None = -1,
                 robot_factory=None, spec: SensorSpec):
        self.log_path = Path(log_path)
        self._open_log = open_log
        self.on_scan = on_scan
        self.on_plate = on_plate
        self.on_failed = on_failed
        self.seed = int(seed)
        self.world = world
        self.time_factor = time_factor
        if scan_period_ms == -1:
            scan_period_ms = None if time_factor else FAST_SCAN_PERIOD_MS
        self.scan_period_ms = scan_period_ms
        self.spec = spec
        self._robot_factory = robot_factory
        self._commands: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        # the newest take the caller ended; the thread stops streaming it early
        self._ended_take = 0
        self._takes = 0
        self._thread: threading.Thread | None = None

    # -- commands (never block) ------------------------------------------------
    def begin(self, plan: dict) -> None:
        """Start the thread (once) and record ``calibration_begin`` with the plan."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="irmap-calibration-rig",
                                            daemon=True)
            self._thread.start()
        self._commands.put(("begin", dict(plan)))

    def place_plate(self, true_cm: float) -> None:
        self._commands.put(("plate", float(true_cm)))

    def station_begin(self, index: int, true_cm: float, n_scans: int) -> int:
        """Record ``station_begin`` and stream ``n_scans`` scans; the take's number."""
        self._takes += 1
        self._commands.put(("station_begin", int(index), float(true_cm), int(n_scans), self._takes))
        return self._takes

    def station_end(self, index: int, accepted: bool) -> None:
        # an int assignment is atomic: the streaming thread sees it at its next scan
        self._ended_take = self._takes
        self._commands.put(("station_end", int(index), bool(accepted)))

    def note(self, text: str) -> None:
        self._commands.put(("note", str(text)))

    def end(self) -> None:
        self._commands.put(("end",))

    def close(self) -> None:
        """Stop the thread; the events already queued still reach the recording."""
        self._commands.put(("close",))
        self._stop.set()

    def wait(self, timeout_s: float = 5.0) -> bool:
        """Wait for the thread to finish after :meth:`close` (tests, shutdown)."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    # -- the thread --------------------------------------------------------------
    def _run(self) -> None:
        from irmap_gui.device.range_error import simulated_nonlinearity
        from irmap_gui.device.simulator import VirtualRobot

        try:
            log = self._open_log(self.log_path)
        except (OSError, ValueError) as exc:
            self.on_failed(f"cannot create the calibration recording {self.log_path}: {exc}")
            return
        try:
            if self._robot_factory is not None:
                robot = self._robot_factory(self.world, self.seed)
            else:
                robot = VirtualRobot(self.world, seed=self.seed, spec=self.spec,
                                     nonlinearity=simulated_nonlinearity(self.spec),
                                     follow_path=False)
            _RigLoop(robot, log, self).run()
        except RigFailure as exc:
            self.on_failed(str(exc))
        except Exception as exc:  # the thread must report, not die silently
            self.on_failed(f"the virtual calibration rig stopped: {type(exc).__name__}: {exc}")
        finally:
            log.close()


class _RigLoop:
    """The rig thread's state: the robot, the log, the decoder and assembler, the clock."""

    #: device time per advance while streaming (one scan period or less)
    STEP_S = 0.02
    #: give up on an answer after this much device time
    ACK_TIMEOUT_S = 2.0

    def __init__(self, robot, log: RigLog, rig: VirtualRig):
        self.robot = robot
        self.log = log
        self.rig = rig
        self.decoder = protocol.FrameDecoder()
        self.assembler = ScanAssembler(rig.spec)

    def run(self) -> None:
        rig = self.rig
        # The robot streams from power-on; the rig only scans during stations.
        self.send(protocol.cmd_stop())
        self.expect_ack("STOP")
        if rig.scan_period_ms is not None:
            self.send(protocol.cmd_rate(int(rig.scan_period_ms)))
            self.expect_ack("RATE")
        while not rig._stop.is_set():
            try:
                cmd = rig._commands.get(timeout=0.2)
            except queue.Empty:
                continue
            if cmd[0] == "close":
                break
            self.execute(cmd)
        # Closing must not lose what the caller already said: the events queued
        # before close (a station's end, a note, calibration_end) still go
        # into the log; nothing more is sent to the device.
        while True:
            try:
                cmd = rig._commands.get_nowait()
            except queue.Empty:
                return
            if cmd[0] in ("station_end", "note", "end"):
                self.execute(cmd)

    def execute(self, cmd: tuple) -> None:
        kind = cmd[0]
        if kind == "begin":
            self.log.event("calibration_begin", time.time(), plan=cmd[1])
        elif kind == "plate":
            true_cm = cmd[1]
            self.send(protocol.cmd_plate(int(round(true_cm * 10.0))))
            self.expect_ack("PLATE")
            self.rig.on_plate(true_cm)
        elif kind == "station_begin":
            _, index, true_cm, n, take = cmd
            self.log.event("station_begin", time.time(), index=index, true_cm=true_cm)
            self.stream(n, take)
        elif kind == "station_end":
            self.log.event("station_end", time.time(), index=cmd[1], accepted=cmd[2])
        elif kind == "note":
            self.log.event("note", time.time(), text=cmd[1])
        elif kind == "end":
            self.log.event("calibration_end", time.time())

    def send(self, line: bytes) -> None:
        self.log.tx(line, time.time())
        self.robot.handle(line)

    def advance(self, dt_s: float, take=None) -> list:
        """Run the robot ``dt_s`` of device time: the frames and the ``(Scan, take)`` it made."""
        rig = self.rig
        if rig.time_factor:
            # paced: device time runs at time_factor x the wall clock
            if rig._stop.wait(dt_s / rig.time_factor):
                return [], []
        data = self.robot.advance(dt_s)
        if not data:
            return [], []
        now = time.time()
        self.log.rx(data, now)
        frames = self.decoder.feed(data)
        scans = []
        for frame in frames:
            scans.extend(self.assembler.push_tagged(frame, now, take))
        return frames, scans

    def expect_ack(self, name: str) -> None:
        rig = self.rig
        waited = 0.0
        while waited <= self.ACK_TIMEOUT_S and not rig._stop.is_set():
            frames, _ = self.advance(0.0 if waited == 0.0 else self.STEP_S)
            for frame in frames:
                if isinstance(frame, protocol.AckFrame) and frame.command == name:
                    if not frame.ok:
                        raise RigFailure(f"the virtual rig refused {name}: {frame.message}")
                    return
            waited += self.STEP_S
        if not rig._stop.is_set():
            raise RigFailure(f"the virtual rig did not answer {name} within "
                             f"{self.ACK_TIMEOUT_S:g} s")

    def stream(self, n_scans: int, take: int) -> None:
        """Deliver ``n_scans`` scans of this take (fewer if the caller ends it), then stop."""
        rig = self.rig
        self.send(protocol.cmd_start())
        sent = 0
        # a scan period is at most 0.16 s: n scans need at most 0.16 n s of
        # device time; give up well after that (the device stopped scanning)
        budget_s = (n_scans + 10) * 0.16 * 3 + 1.0
        t = 0.0
        while sent < n_scans and not rig._stop.is_set() and rig._ended_take < take:
            if t > budget_s:
                raise RigFailure(f"the virtual rig sent {sent} of {n_scans} scans in "
                                 f"{t:.0f} s of device time")
            _, scans = self.advance(self.STEP_S, take)
            for scan, tag in scans:
                # a scan the assembler held back from an ended take belongs to no one now
                if tag == take and sent < n_scans:
                    rig.on_scan(scan, take)
                    sent += 1
            t += self.STEP_S
        self.send(protocol.cmd_stop())
        self.expect_ack("STOP")
