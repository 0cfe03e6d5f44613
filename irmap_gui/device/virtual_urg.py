"""A virtual Hokuyo URG-04LX speaking SCIP 2.0, on the virtual robot, on a pty.

:class:`VirtualUrg` is a byte device like
:class:`~irmap_gui.device.simulator.VirtualRobot` (``advance(dt_s) -> bytes``,
``handle(bytes)``): the robot drives the world's path, the URG on it answers
SCIP 2.0 commands and streams ``MD``/``MS`` scans ray-cast in the world, with
the URG-04LX's range noise (±10 mm up to 1 m, ±1 % beyond: a Gaussian of half
that, clipped at it). A URG has no odometry: the robot's own frames (``$ODO``,
today's protocol) come out of :meth:`VirtualUrg.take_odometry`, which
:func:`start_pty` serves on a second pty when asked.

Started with ``scip1=True`` the device answers in SCIP 1.1 (a one-character
status, no check character) until the host sends ``SCIP2.0``, as older
firmware does.
"""

from __future__ import annotations

import math
import re
import threading

import numpy as np

from irmap_gui.device import scip
from irmap_gui.device.simulator import VirtualRobot
from irmap_gui.device.virtual_port import PtyRunner
from irmap_gui.device.world import World, cast_rays, sensor_pose

#: Steps the URG-04LX's mirror has (0..768); AMIN..AMAX are measured.
N_STEPS = 769
FIRMWARE = "irmap-virtual-urg-1"
SERIAL = "H0000001"
_CMD = re.compile(rb"(?P<cmd>[A-Z]{2})(?P<args>[0-9]*)(?:;(?P<tag>[ -~]{0,16}))?\Z")


def urg_noise_cm(true_cm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The URG-04LX's range error: within ±1 cm to 1 m and ±1 % beyond."""
    bound = np.where(true_cm <= 100.0, 1.0, 0.01 * true_cm)
    return np.clip(rng.standard_normal(true_cm.shape) * bound / 2.0, -bound, bound)


class VirtualUrg:
    """The virtual robot carrying a URG-04LX, as a SCIP 2.0 byte device.

    Parameters
    ----------
    world : World or str
    seed : int
        Seed of the range noise and of the robot's own randomness.
    layout : scip.UrgLayout
    scip1 : bool
        Start in SCIP 1.1.
    clock_start_ms : int
        The time stamp counter at power-on (to test its 24-bit wrap).
    follow_path : bool
        The robot drives the world's path, setting off at its start pose when
        the host first asks for a scan (``MD``/``MS``/``GD``/``GS``), as a run
        starts when its recording does: a run recorded without odometry then
        begins where the world says it starts, the frame its map is scored
        in (a robot that drove off at power-on began its log wherever the
        host's connection found it).
    """

    def __init__(self, world, seed: int = 0, *, layout: scip.UrgLayout = scip.URG_04LX,
                 scip1: bool = False, clock_start_ms: int = 0, follow_path: bool = True):
        self.world = world if isinstance(world, World) else World.load(world)
        self.layout = layout
        self.spec = scip.urg_spec(layout)
        self.robot = VirtualRobot(self.world, seed=seed, follow_path=follow_path)
        self._set_off = self.robot.mode == "path"
        if self._set_off:
            self.robot.mode = "idle"
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x0C]))
        self.scip2 = not scip1
        self.laser = False
        self.adjust_mode = False
        self.clock_start_ms = int(clock_start_ms)
        self._stream: dict | None = None
        self._next_scan_ms = 0
        self._target_ms = 0.0
        self._robot_ms = 0.0
        self._out = bytearray()
        self._odo = bytearray()
        self._odo_lock = threading.Lock()
        self._line = bytearray()
        self.scans_sent = 0
        #: (timestamp_ms, true pose, true ranges cm of steps AMIN..AMAX) of recent scans
        self.sent: list = []
        self._angles = (np.arange(N_STEPS) - layout.afrt) * layout.step_rad

    # -- time ----------------------------------------------------------------
    @property
    def t_ms(self) -> int:
        return self.robot.t_ms

    def timestamp(self) -> int:
        return (self.clock_start_ms + self.robot.t_ms) % scip.TIMESTAMP_WRAP

    # -- the byte device ------------------------------------------------------
    def advance(self, dt_s: float) -> bytes:
        """Run for ``dt_s`` seconds; the SCIP bytes sent (odometry: :meth:`take_odometry`)."""
        if not (dt_s >= 0.0) or not math.isfinite(dt_s):
            raise ValueError(f"dt_s must be a finite number >= 0, got {dt_s!r}")
        self._target_ms += dt_s * 1000.0
        while self._stream is not None and self._next_scan_ms <= self._target_ms + 1e-6:
            self._robot_to(self._next_scan_ms)  # the scan sees from the pose of its moment
            self._emit_scan()
        self._robot_to(self._target_ms)
        out = bytes(self._out)
        self._out.clear()
        return out

    def _robot_to(self, t_ms: float) -> None:
        data = self.robot.advance(max(t_ms - self._robot_ms, 0.0) / 1000.0)
        self._robot_ms = max(self._robot_ms, t_ms)
        if data:
            # the robot's own frames, without its PB9-01 scans: the odometry port
            keep = b"".join(line for line in data.splitlines(keepends=True)
                            if not line.startswith(b"$SCAN,"))
            with self._odo_lock:
                self._odo += keep
                if len(self._odo) > 1 << 20:  # nobody serves it: do not grow without end
                    del self._odo[: len(self._odo) - (1 << 19)]

    def take_odometry(self) -> bytes:
        with self._odo_lock:
            out = bytes(self._odo)
            self._odo.clear()
        return out

    def handle(self, data: bytes) -> None:
        """Bytes from the host: each complete line is a command."""
        buf = self._line + data
        *lines, rest = buf.split(b"\n")
        self._line = bytearray(rest[-64:])
        for line in lines:
            self._command(line.rstrip(b"\r"))

    # -- commands -------------------------------------------------------------
    def _reply(self, echo: bytes, status: str, body: bytes = b"") -> None:
        if self.scip2:
            self._out += scip.encode_reply(echo, status, body)
        else:
            self._out += echo + b"\n" + status[-1:].encode() + b"\n\n"

    def _command(self, line: bytes) -> None:
        if not line:
            return
        if line == b"SCIP2.0":
            if self.scip2:
                self._reply(line, "0E")       # not a SCIP 2.0 command: already there
            else:
                self._out += b"SCIP2.0\n0\n\n"
                self.scip2 = True
            return
        if not self.scip2:
            self._out += line[:32] + b"\nE\n\n"  # SCIP 1.1 refuses what it does not know
            return
        m = _CMD.match(line)
        if m is None:
            self._reply(line[:32].replace(b"\r", b""), "0E")
            return
        cmd, args = m.group("cmd").decode(), m.group("args")
        if cmd in ("MD", "MS"):
            self._md(line, cmd, args)
        elif cmd in ("GD", "GS"):
            self._gd(line, cmd, args)
        elif cmd == "VV" and not args:
            self._reply(line, "00", b"".join(scip.info_line(k, v) for k, v in (
                ("VEND", "Hokuyo Automatic Co.,Ltd."), ("PROD", "SOKUIKI Sensor URG-04LX"),
                ("FIRM", FIRMWARE), ("PROT", "SCIP 2.0"), ("SERI", SERIAL))))
        elif cmd == "PP" and not args:
            la = self.layout
            self._reply(line, "00", b"".join(scip.info_line(k, v) for k, v in (
                ("MODL", f"{la.model}(Hokuyo Automatic Co.,Ltd.)"), ("DMIN", str(la.dmin_mm)),
                ("DMAX", str(la.dmax_mm)), ("ARES", str(la.ares)), ("AMIN", str(la.amin)),
                ("AMAX", str(la.amax)), ("AFRT", str(la.afrt)), ("SCAN", str(la.scan_rpm)))))
        elif cmd == "II" and not args:
            self._reply(line, "00", b"".join(scip.info_line(k, v) for k, v in (
                ("MODL", self.layout.model), ("LASR", "ON" if self.laser else "OFF"),
                ("SCSP", f"Initial({self.layout.scan_rpm})[rpm]"),
                ("MESM", "Measuring" if self._stream else "Idle"), ("SBPS", "USB only"),
                ("TIME", scip.encode_int(self.timestamp(), 4).decode()),
                ("STAT", "Sensor works well."))))
        elif cmd == "BM" and not args:
            self._reply(line, "02" if self.laser else "00")
            self.laser = True
        elif cmd in ("QT", "RS") and not args:
            self._stream = None
            self.laser = False
            self.adjust_mode = False
            self._reply(line, "00")
        elif cmd == "TM" and args in (b"0", b"1", b"2"):
            mode = int(args)
            if mode == 0:
                self._stream = None
                self.laser = False
                self.adjust_mode = True
                self._reply(line, "00")
            elif mode == 1:
                if self.adjust_mode:
                    self._reply(line, "00", scip.timestamp_line(self.timestamp()))
                else:
                    self._reply(line, "01")
            else:
                self.adjust_mode = False
                self._reply(line, "00")
        else:
            self._reply(line, "0E")

    def _steps(self, args: bytes, md: bool):
        n = 13 if md else 10
        if len(args) != n:
            return None, "0C"
        start, end, cluster = int(args[0:4]), int(args[4:8]), int(args[8:10])
        if end >= N_STEPS:
            return None, "04"
        if end < start:
            return None, "05"
        p = {"start": start, "end": end, "cluster": max(cluster, 1)}
        if md:
            p["interval"], p["scans"] = int(args[10:11]), int(args[11:13])
        return p, "00"

    def _md(self, line: bytes, cmd: str, args: bytes) -> None:
        p, status = self._steps(args, True)
        if p is None or self.adjust_mode:
            self._reply(line, status if p is None else "0X")
            return
        self._reply(line, "00")
        self.laser = True
        self._start_path()
        p.update(chars=scip.CHARS[cmd], cmd=cmd, tag=line[2 + 13:], sent=0)
        self._stream = p
        self._next_scan_ms = self.robot.t_ms + int(round(self.layout.scan_period_s * 1000))

    def _gd(self, line: bytes, cmd: str, args: bytes) -> None:
        p, status = self._steps(args, False)
        if p is None or not self.laser:
            self._reply(line, status if p is None else "10")
            return
        self._start_path()
        values = self._values(p)
        self._out += scip.encode_scan_reply(line, "00", self.timestamp(), values,
                                            scip.CHARS[cmd])

    def _start_path(self) -> None:
        # once: a host driving the robot itself (DRIVE on the odometry port) keeps it
        if self._set_off:
            self._set_off = False
            if self.robot.mode == "idle":
                self.robot.mode = "path"

    # -- scans -----------------------------------------------------------------
    def _ranges_mm(self) -> np.ndarray:
        """Readings of all steps (mm; 0 = no return, the URG's error code)."""
        pose = self.robot.pose
        sx, sy, sh = sensor_pose(pose, self.spec)
        segs, gl = self.world.segments_with_plate(sx, sy, sh, None)
        ang = pose.theta_rad + self._angles
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        origins = np.broadcast_to(np.array([sx, sy]), (N_STEPS, 2))
        true_cm = cast_rays(origins, dirs, segs, gl).distance_cm
        la = self.layout
        finite = np.isfinite(true_cm)
        reading = np.where(finite, true_cm, 0.0)
        reading = reading + np.where(finite, urg_noise_cm(reading, self._rng), 0.0)
        mm = np.round(reading * 10.0).astype(np.int64)
        bad = ~finite | (mm < la.dmin_mm) | (mm > la.dmax_mm)
        mm[bad] = 0
        steps = np.arange(N_STEPS)
        mm[(steps < la.amin) | (steps > la.amax)] = 0
        self.sent.append((self.timestamp(), pose, true_cm[la.amin:la.amax + 1]))
        del self.sent[:-50]
        return mm

    def _values(self, p: dict) -> np.ndarray:
        mm = self._ranges_mm()[p["start"]:p["end"] + 1]
        c = p["cluster"]
        if c > 1:
            # a cluster reports its nearest valid reading (0 when none is valid)
            pad = (-len(mm)) % c
            g = np.concatenate([mm, np.zeros(pad, dtype=np.int64)]).reshape(-1, c)
            g = np.where(g >= self.layout.dmin_mm, g, np.iinfo(np.int64).max)
            mm = g.min(axis=1)
            mm[mm == np.iinfo(np.int64).max] = 0
        if p.get("chars") == 2:
            mm = np.minimum(mm, 4095)
        return mm

    def _emit_scan(self) -> None:
        s = self._stream
        period = int(round(self.layout.scan_period_s * 1000))
        self._next_scan_ms += period * (1 + s["interval"])
        values = self._values(s)
        s["sent"] += 1
        remaining = max(s["scans"] - s["sent"], 0) if s["scans"] else 0
        echo = b"%s%04d%04d%02d%d%02d" % (s["cmd"].encode(), s["start"], s["end"], s["cluster"],
                                          s["interval"], remaining) + s["tag"]
        self._out += scip.encode_scan_reply(echo, "99", self.timestamp(), values, s["chars"])
        self.scans_sent += 1
        if s["scans"] and s["sent"] >= s["scans"]:
            self._stream = None


class _OdometryDevice:
    """The robot's odometry side of a :class:`VirtualUrg`, for a second pty.

    Time is advanced by the URG's runner; this one only hands on what the
    robot sent, and the host's commands to the robot.
    """

    def __init__(self, urg: VirtualUrg):
        self.urg = urg

    def advance(self, dt_s: float) -> bytes:
        return self.urg.take_odometry()

    def handle(self, data: bytes) -> None:
        self.urg.robot.handle(data)


class UrgRunner:
    """A virtual URG on a pty, and optionally its robot's odometry on a second one.

    Attributes
    ----------
    path, link : the URG's pty (and its symlink)
    odom_path, odom_link : the odometry pty, or None
    urg : VirtualUrg
    """

    def __init__(self, urg: VirtualUrg, speed=1.0, link=None, odom_link=None, odometry=False):
        self.urg = urg
        self._odo = None
        if odometry or odom_link is not None:
            self._odo = PtyRunner(_OdometryDevice(urg), speed=speed, link=odom_link)
        try:
            self._urg = PtyRunner(urg, speed=speed, link=link)
        except BaseException:
            if self._odo is not None:
                self._odo._close_transport()
            raise
        self.path = self._urg.path
        self.link = self._urg.link
        self.odom_path = self._odo.path if self._odo else None
        self.odom_link = self._odo.link if self._odo else None

    def start(self) -> "UrgRunner":
        if self._odo is not None:
            self._odo.start()
        self._urg.start()
        return self

    @property
    def running(self) -> bool:
        return self._urg.running

    @property
    def error(self):
        return self._urg.error or (self._odo.error if self._odo else None)

    def stop(self, timeout: float = 5.0) -> None:
        self._urg.stop(timeout)
        if self._odo is not None:
            self._odo.stop(timeout)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def start_pty(world="lecture_room", seed: int = 0, speed=1.0, link=None, odom_link=None,
              odometry: bool = False, **urg_kwargs) -> UrgRunner:
    """Start a virtual URG on a pseudo-terminal (and its odometry on another).

    ``odometry=True`` or an ``odom_link`` serves the robot's ``$ODO`` frames on
    a second pty (``.odom_path``).
    """
    urg = VirtualUrg(world, seed, **urg_kwargs)
    return UrgRunner(urg, speed=speed, link=link, odom_link=odom_link,
                     odometry=odometry).start()
