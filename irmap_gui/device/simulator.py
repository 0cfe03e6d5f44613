"""The virtual robot: KOMA with a PB9-01 scanner in a floorplan world.

:class:`VirtualRobot` is an in-process byte device driven by a clock: the
caller advances device time with :meth:`VirtualRobot.advance`, which returns
the bytes the robot sends (``$ID``, ``$ODO``, ``$SCAN``, ``$ACK`` frames,
encoded by :mod:`irmap_gui.device.protocol`), and hands it the host's bytes
with :meth:`VirtualRobot.handle`. No threads and no wall clock inside, so
tests and log generation run as fast as the computer allows; the pty and TCP
runners in :mod:`irmap_gui.device.virtual_port` pace it by the wall clock.

The reading model (documented with its numbers in ``docs/simulator.md``):

* the true distance ``d`` of each of the 91 beams by ray casting from the
  sensor's mounting pose;
* ``d`` outside 10-300 cm: no return (wire code 0);
* a glossy surface hit at an incidence angle beyond
  ``glossy_incidence_deg`` mirrors the beam: it is lost with probability
  ``glossy_p_lost``, or with probability ``glossy_p_mirror`` it returns along
  the mirrored path and reads that path's whole length (a spurious long
  return, when it is within range); otherwise it returns normally;
* a glass pane lets the beam pass on to what lies behind it with
  probability ``glass_p_pass``; otherwise it returns weakly from the pane
  nearer the normal than ``glass_incidence_deg``, and more obliquely it
  follows the mirrored path (``glass_p_mirror``) or is lost;
* the reading is the inverse of the paper's corrector (eq. 2) at ``d``, plus
  Gaussian noise of ``sigma(reading)`` (eq. 1);
* the beams are measured one after the other during the 160 ms sweep, each
  from the pose the robot has at that moment; the scan's time stamp is the
  end of the sweep.

All randomness comes from one seed: the same world, seed and host commands
give the same bytes.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from irmap_gui.core.corrector import PAPER_CORRECTOR, Corrector
from irmap_gui.core.scan import Pose
from irmap_gui.core.spec import PB9_01, SensorSpec
from irmap_gui.device import protocol
from irmap_gui.device.world import World, beam_directions, cast_rays, sensor_pose

#: Physics step of the simulation (ms). Every device time is a multiple of it.
STEP_MS = 10
#: Period of ``$ODO`` frames (ms): 50 Hz.
ODOMETRY_PERIOD_MS = 20
#: A ``DRIVE`` command holds for this long; then the robot stops (safety timeout).
DRIVE_TIMEOUT_MS = 500
#: Firmware string in the ``$ID`` frame.
FIRMWARE = "irmap-virtual-1"
#: Shortest scan period the virtual scanner accepts with ``RATE`` (ms).
MIN_SCAN_PERIOD_MS = 20
#: Glass panes one beam can pass through in a row; at the next it stops.
GLASS_PANES = 3
#: A step turns (for wheel slip) when the robot's true heading changes faster than this (rad/s).
SLIP_TURN_RAD_S = math.radians(20.0)
#: A path corner turning more than this (deg) is sharp: the robot drives to its waypoint
#: and turns there, instead of cutting it with the look-ahead point (a path that
#: reverses on itself would otherwise leave the look-ahead point behind the robot).
SHARP_CORNER_DEG = 120.0
#: Within this distance (cm) of a sharp corner's waypoint the robot has reached it.
CORNER_REACHED_CM = 3.0
#: How many scan poses :attr:`VirtualRobot.scan_poses` keeps (about 4 h at 160 ms).
SCAN_POSES_KEPT = 100_000


class ReadingModel:
    """The virtual PB9-01: true distances in, wire readings (mm) out.

    Parameters
    ----------
    world : World
        Supplies the reflection parameters (``world.sensor``).
    spec : SensorSpec
    nonlinearity : Corrector
        The sensor's reading is ``nonlinearity.inverse_m(true)``: the inverse
        of the corrector, so the corrector undoes it.
    """

    def __init__(self, world: World, spec: SensorSpec = PB9_01,
                 nonlinearity: Corrector = PAPER_CORRECTOR):
        self.world = world
        self.spec = spec
        p = world.sensor
        self.cos_glossy = math.cos(math.radians(p["glossy_incidence_deg"]))
        self.p_lost = float(p["glossy_p_lost"])
        self.p_mirror = float(p["glossy_p_mirror"])
        self.p_dropout = float(p["p_dropout"])
        self.noise = bool(p["noise"])
        self.sweep_s = float(p["sweep_s"])
        self.p_glass_pass = float(p["glass_p_pass"])
        self.cos_glass = math.cos(math.radians(p["glass_incidence_deg"]))
        self.p_glass_mirror = float(p["glass_p_mirror"])
        # The inverse network tabulated every 0.05 cm over 5-320 cm (true
        # distance; wider for a scanner of a wider range) and interpolated: the
        # bisection of Corrector.inverse_m on every beam of every scan would
        # dominate the simulation's cost, and the table's interpolation error
        # is below 1e-4 cm.
        lo = min(5.0, 0.5 * float(spec.min_range_cm))
        hi = max(320.0, float(spec.max_range_cm) + 20.0)
        self._true_tab_cm = np.arange(lo, hi + 1e-4, 0.05)
        self._read_tab_cm = np.asarray(nonlinearity.inverse_m(self._true_tab_cm / 100.0)) * 100.0

    def reading_cm(self, true_cm) -> np.ndarray:
        """Noise-free reading (cm) for a true distance (cm): the sensor's nonlinearity."""
        return np.interp(true_cm, self._true_tab_cm, self._read_tab_cm)

    def scan(self, pose: Pose, rng: np.random.Generator, plate_cm: float | None = None,
             beam_poses=None):
        """One scan from a robot pose.

        Parameters
        ----------
        pose : Pose
            Robot pose at the scan's time stamp (the end of the sweep).
        rng : numpy.random.Generator
        plate_cm : float or None
            Distance of the calibration plate from the sensor, if the world has one.
        beam_poses : (n_beams, 3) array_like, optional
            Robot pose (x_cm, y_cm, theta_rad) at the moment each beam is
            measured, for a scan taken while the robot moves; default ``pose``
            for every beam.

        Returns
        -------
        ranges_mm : (n_beams,) ndarray of int64
            Wire values, 0 = no return.
        true_cm : (n_beams,) ndarray
            True distance of each beam's first surface (inf where none).
        """
        n = self.spec.n_beams
        # Draw every random number of the scan up front, the same count every
        # time, so one beam's fate never shifts the draws of the others.
        u_glossy = rng.random(n)
        u_drop = rng.random(n)
        gauss = rng.standard_normal(n)
        # drawn only in worlds with glass, so the streams of the others stay as they were
        u_glass = rng.random((n, GLASS_PANES)) if self.world.has_glass else None

        sx, sy, sh = sensor_pose(pose, self.spec)
        segs, gl = self.world.segments_with_plate(sx, sy, sh, plate_cm)
        if beam_poses is None:
            origins = np.broadcast_to(np.array([sx, sy]), (n, 2))
            dirs = beam_directions(sh, self.spec)
        else:
            bp = np.asarray(beam_poses, dtype=float)
            m = self.spec.mount
            c, s_ = np.cos(bp[:, 2]), np.sin(bp[:, 2])
            origins = np.stack([bp[:, 0] + c * m.x_cm - s_ * m.y_cm,
                                bp[:, 1] + s_ * m.x_cm + c * m.y_cm], axis=1)
            ang = bp[:, 2] + m.theta_rad + self.spec.beam_angles_rad
            dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        hits = cast_rays(origins, dirs, segs, gl)
        true_cm = hits.distance_cm
        glossy = hits.glossy
        cos_inc, normal = hits.cos_incidence, hits.normal
        lost = np.zeros(n, dtype=bool)
        mirrored = np.zeros(n, dtype=bool)
        if u_glass is not None:
            true_cm, glossy, cos_inc, normal, lost, mirrored = self._through_glass(
                origins, dirs, segs, gl, self.world.glass_with_plate(plate_cm), hits, u_glass)
        path_cm = true_cm.copy()

        specular = glossy & (cos_inc < self.cos_glossy)
        lost |= specular & (u_glossy < self.p_lost)
        mirrored |= specular & ~lost & (u_glossy < self.p_lost + self.p_mirror)
        if np.any(mirrored):
            idx = np.nonzero(mirrored)[0]
            d = dirs[idx]
            nrm = normal[idx]
            hit_pts = origins[idx] + d * true_cm[idx, None]
            refl = d - 2.0 * np.sum(d * nrm, axis=1)[:, None] * nrm
            second = cast_rays(hit_pts, refl, segs, gl, min_t=1e-3)
            path_cm[idx] = true_cm[idx] + second.distance_cm
        lost |= u_drop < self.p_dropout

        in_range = (true_cm >= self.spec.min_range_cm) & (true_cm <= self.spec.max_range_cm)
        # a mirrored return must also come back within the sensor's reach
        valid = in_range & ~lost & (path_cm <= self.spec.max_range_cm)
        reading = self.reading_cm(np.where(valid, path_cm, self.spec.min_range_cm))
        if self.noise:
            reading = reading + gauss * self.spec.sigma_cm(reading)
        mm = np.where(valid, np.maximum(np.rint(reading * 10.0), 1.0), 0.0).astype(np.int64)
        return mm, true_cm

    def _through_glass(self, origins, dirs, segs, gl, glass, hits, u_glass):
        """Follow the beams through the glass panes they meet.

        A beam on a pane passes (straight on, to the next surface) when its
        draw for that pane is below ``glass_p_pass``; otherwise it stops
        there: near the normal the pane returns it (a weak reflection: the
        reading is the pane's distance), more obliquely it is mirrored with
        probability ``glass_p_mirror`` or lost.

        Returns
        -------
        true_cm, glossy, cos_incidence, normal : per beam, of the surface that ends the beam
        lost, mirrored : (n,) bool
            The beam's fate on a pane (mirrored beams follow the mirrored path).
        """
        n = len(dirs)
        dist = hits.distance_cm.copy()
        seg = hits.segment.copy()
        glossy = hits.glossy.copy()
        cos_inc = hits.cos_incidence.copy()
        normal = hits.normal.copy()
        lost = np.zeros(n, dtype=bool)
        mirrored = np.zeros(n, dtype=bool)
        flying = np.ones(n, dtype=bool)  # still travelling on behind the panes passed so far
        p_mirror = self.p_glass_pass + (1.0 - self.p_glass_pass) * self.p_glass_mirror
        for k in range(GLASS_PANES):
            on_glass = flying & (seg >= 0) & glass[np.maximum(seg, 0)]
            if not on_glass.any():
                break
            u = u_glass[:, k]
            passes = on_glass & (u < self.p_glass_pass)
            oblique = on_glass & ~passes & (cos_inc < self.cos_glass)
            mirrored |= oblique & (u < p_mirror)
            lost |= oblique & (u >= p_mirror)
            flying &= ~(on_glass & ~passes)
            if k == GLASS_PANES - 1 or not passes.any():
                break
            idx = np.nonzero(passes)[0]
            start = origins[idx] + dirs[idx] * dist[idx, None]
            nxt = cast_rays(start, dirs[idx], segs, gl, min_t=1e-3)
            dist[idx] += nxt.distance_cm
            seg[idx] = nxt.segment
            glossy[idx] = nxt.glossy
            cos_inc[idx] = nxt.cos_incidence
            normal[idx] = nxt.normal
        glossy &= ~glass[np.maximum(seg, 0)]  # a beam ending on a pane has met its fate there
        return dist, glossy, cos_inc, normal, lost, mirrored


@dataclass
class _Drive:
    """The robot's mechanical and odometric state."""

    x: float
    y: float
    th: float
    odo_x: float
    odo_y: float
    odo_th: float
    left_cm: float = 0.0  # measured travel of each wheel (cm), what the encoders count
    right_cm: float = 0.0


class VirtualRobot:
    """KOMA with a PB9-01 in a world, as a byte device.

    It streams from power-on (an ``$ID`` frame, then ``$ODO`` at 50 Hz and a
    ``$SCAN`` every scan period) and follows the world's path, until the host
    says otherwise: ``START``/``STOP`` streaming, ``ONCE``, ``RATE``,
    ``IDENT``, ``DRIVE`` (overrides the path; stops after
    :data:`DRIVE_TIMEOUT_MS` without a new one), ``HALT`` (stops, ends path
    following), ``PLATE`` (the calibration rig's plate). Every command is
    answered with ``$ACK``.

    Parameters
    ----------
    world : World or str
        A world or the name / path of one.
    seed : int
        Seed of all randomness (reading noise, specular loss, odometry noise).
    spec : SensorSpec
        The scanner (beam layout, mount, range limits, eq. 1 coefficients).
    nonlinearity : Corrector
        The sensor's nonlinearity is the inverse of this corrector.
    follow_path : bool
        Drive the world's path from power-on (default). False: stand still
        until a ``DRIVE`` command.
    """

    def __init__(self, world, seed: int = 0, *, spec: SensorSpec = PB9_01,
                 nonlinearity: Corrector = PAPER_CORRECTOR, follow_path: bool = True):
        self.world = world if isinstance(world, World) else World.load(world)
        self.spec = spec
        self.seed = int(seed)
        # a third stream for wheel slip: the first two are those of robots before slip existed
        sensor_ss, odo_ss, slip_ss = np.random.SeedSequence(self.seed).spawn(3)
        self._rng = np.random.default_rng(sensor_ss)
        self._odo_rng = np.random.default_rng(odo_ss)
        self._slip_rng = np.random.default_rng(slip_ss)
        self.model = ReadingModel(self.world, spec, nonlinearity)
        r = self.world.robot
        self.wheel_base_cm = float(r["wheel_base_cm"])
        self.cm_per_tick = 2.0 * math.pi * float(r["wheel_radius_cm"]) / int(r["ticks_per_rev"])
        self.odometry_noise = float(r["odometry_noise"])
        self.odometry_scale = float(r["odometry_scale"])
        self.odometry_drift_rad_per_cm = math.radians(float(r["odometry_drift_deg_per_m"])) / 100.0
        self.slip_per_s = float(r["odometry_slip_per_s"])
        self.slip_fraction = float(r["odometry_slip_fraction"])
        #: wheel slips so far (device steps whose measured travel was made too long)
        self.slips = 0
        self.max_speed = float(r["max_speed_cm_s"])
        self.max_omega = math.radians(float(r["max_omega_deg_s"]))
        self.lookahead = float(r["lookahead_cm"])

        sp = self.world.start_pose
        self._d = _Drive(sp.x_cm, sp.y_cm, sp.theta_rad, sp.x_cm, sp.y_cm, sp.theta_rad)
        self.t_ms = 0
        self._target_ms = 0.0
        self.scan_period_ms = int(round(spec.scan_period_s * 1000))
        self.streaming = True
        self.seq = 0
        self._next_scan_ms = self.scan_period_ms
        self._next_odo_ms = 0
        self._once = False
        self.plate_cm = self.world.plate.distance_cm if self.world.plate else None

        self._path_xy, self._path_speed = _polyline(
            [(sp.x_cm, sp.y_cm)], [(w.x_cm, w.y_cm, w.speed_cm_s) for w in self.world.path])
        self._sharp = _sharp_corners(self._path_xy)
        self._seg = 0  # index of the path segment being followed
        self.mode = "path" if (follow_path and len(self._path_xy) >= 2) else "idle"
        self._cmd_v = 0.0
        self._cmd_w = 0.0
        self._drive_until_ms = 0

        self._decoder = protocol.FrameDecoder(on_reject=self._on_reject)
        self._out = bytearray()
        self._out += self._identity()
        self._emit_odometry()  # the pose at power-on
        self._next_odo_ms = ODOMETRY_PERIOD_MS
        #: true poses of the scans, in order (for ground truth and tests); bounded
        #: so that a robot left running for days does not grow without limit
        self.scan_poses: collections.deque = collections.deque(maxlen=SCAN_POSES_KEPT)
        #: ``(seq, t_s, x_cm, y_cm, theta_rad)`` of each scan's true pose at its time stamp, as
        #: ``RUN.truth.npz`` stores them (``docs/simulator.md``); bounded like :attr:`scan_poses`
        self.scan_truth: collections.deque = collections.deque(maxlen=SCAN_POSES_KEPT)
        # recent true poses (t_ms, x, y, unwrapped theta), for the beams of a sweep
        self._history: collections.deque = collections.deque(maxlen=64)
        self._history.append((0, sp.x_cm, sp.y_cm, sp.theta_rad))

    # -- public state ---------------------------------------------------------
    @property
    def pose(self) -> Pose:
        """The true pose of the robot (cm, cm, rad)."""
        return Pose(self._d.x, self._d.y, self._d.th)

    @property
    def odometry_pose(self) -> Pose:
        """The pose the wheel encoders give (equal to :attr:`pose` without odometry noise)."""
        return Pose(self._d.odo_x, self._d.odo_y, self._d.odo_th)

    @property
    def t_s(self) -> float:
        return self.t_ms / 1000.0

    @property
    def path_done(self) -> bool:
        return self.mode == "done"

    # -- the byte device --------------------------------------------------------
    def advance(self, dt_s: float) -> bytes:
        """Run the robot for ``dt_s`` seconds of device time; the bytes it sent.

        Time advances in whole :data:`STEP_MS` steps; a remainder is carried
        to the next call. ``advance(0)`` returns pending answers to commands.
        """
        if not (dt_s >= 0.0) or not math.isfinite(dt_s):
            raise ValueError(f"dt_s must be a finite number >= 0, got {dt_s!r}")
        self._target_ms += dt_s * 1000.0
        while self.t_ms + STEP_MS <= self._target_ms + 1e-6:
            self._step()
        out = bytes(self._out)
        self._out.clear()
        return out

    def handle(self, data: bytes) -> None:
        """Take bytes from the host; complete commands are executed at once.

        Answers (``$ACK``, ``$ID``) come out of the next :meth:`advance`.
        """
        for frame in self._decoder.feed(data):
            if isinstance(frame, protocol.CommandFrame):
                self._command(frame)
            # other frame types from the host are ignored, as a device would

    # -- commands ---------------------------------------------------------------
    def _on_reject(self, rej: protocol.Rejection) -> None:
        # Answer a malformed command so a host sees why it was refused; other
        # line noise is ignored, as a real device does.
        if rej.head.startswith(b"$CMD,") and rej.reason in ("bad_fields", "unknown_type"):
            name = rej.head[5:].split(b",")[0].split(b"*")[0]
            name_s = name.decode("ascii", "replace")
            if not (name_s.isalpha() and name_s.isupper() and len(name_s) <= 16):
                name_s = "CMD"
            self._ack(name_s, False, rej.message.replace("$", "").replace("*", "").replace(",", ";")[:200])

    def _ack(self, name: str, ok: bool, message: str = "") -> None:
        self._out += protocol.encode_ack(name, ok, message)

    def _command(self, cmd: protocol.CommandFrame) -> None:
        name, args = cmd.name, cmd.args
        if name == "START":
            self.streaming = True
            self._next_scan_ms = self.t_ms + self.scan_period_ms
            self._ack(name, True)
        elif name == "STOP":
            self.streaming = False
            self._ack(name, True)
        elif name == "ONCE":
            self._once = True
            self._ack(name, True)
        elif name == "RATE":
            period = int(args[0])
            if period < MIN_SCAN_PERIOD_MS:
                self._ack(name, False, f"scan period {period} ms is below {MIN_SCAN_PERIOD_MS} ms")
                return
            self.scan_period_ms = int(math.ceil(period / STEP_MS) * STEP_MS)
            self._next_scan_ms = self.t_ms + self.scan_period_ms
            self._ack(name, True, f"period {self.scan_period_ms} ms")
        elif name == "IDENT":
            self._ack(name, True)
            self._out += self._identity()
        elif name == "DRIVE":
            self.mode = "drive"
            self._cmd_v = args[0] / 10.0
            self._cmd_w = math.radians(args[1] / 1000.0)
            self._drive_until_ms = self.t_ms + DRIVE_TIMEOUT_MS
            self._ack(name, True)
        elif name == "HALT":
            self.mode = "idle"
            self._cmd_v = self._cmd_w = 0.0
            self._ack(name, True)
        elif name == "PLATE":
            if self.world.plate is None:
                self._ack(name, False, f"world {self.world.name} has no calibration plate")
                return
            cm = args[0] / 10.0
            if not (1.0 <= cm <= 1000.0):
                self._ack(name, False, f"plate distance {args[0]} mm is outside 10-10000 mm")
                return
            self.plate_cm = cm
            self._ack(name, True, f"plate at {args[0]} mm")
        else:  # pragma: no cover - the decoder only passes known commands
            self._ack(name, False, "unknown command")

    # -- simulation ----------------------------------------------------------------
    def _identity(self) -> bytes:
        step_mdeg = int(round(self.spec.angular_step_deg * 1000))
        # the profile's own first beam: a layout need not be symmetric (a URG's is not)
        first = int(round(math.degrees(float(self.spec.beam_angles_rad[0])) * 1000))
        return protocol.encode_identity(self.spec.model, FIRMWARE, self.spec.n_beams, first,
                                        step_mdeg, self.scan_period_ms)

    def _step(self) -> None:
        dt = STEP_MS / 1000.0
        v, w = self._control()
        self._integrate(v, w, dt)
        self.t_ms += STEP_MS
        self._history.append((self.t_ms, self._d.x, self._d.y, self._d.th))
        odo_due = self.streaming and self.t_ms >= self._next_odo_ms
        scan_due = (self.streaming and self.t_ms >= self._next_scan_ms) or self._once
        if odo_due or scan_due:
            # every scan has an odometry frame at its own time, for the assembler
            self._emit_odometry()
            if odo_due:
                self._next_odo_ms = self.t_ms + ODOMETRY_PERIOD_MS
        if scan_due:
            self._emit_scan()
            self._once = False
            if self.streaming and self.t_ms >= self._next_scan_ms:
                self._next_scan_ms += self.scan_period_ms

    def _emit_odometry(self) -> None:
        d = self._d
        self._out += protocol.encode_odometry(
            self.t_ms, int(round(d.odo_x * 10.0)), int(round(d.odo_y * 10.0)),
            int(round(math.degrees(d.odo_th) * 1000.0)),
            int(round(d.left_cm / self.cm_per_tick)), int(round(d.right_cm / self.cm_per_tick)))

    def _beam_poses(self):
        """Robot pose at each beam's moment of the sweep, or None when standing still.

        The mirror sweeps from beam 0 (rightmost) to the last beam in
        ``sweep_s`` (at most the scan period), ending at the scan's time stamp.
        """
        sweep_ms = min(self.model.sweep_s * 1000.0, float(self.scan_period_ms), 600.0)
        if sweep_ms <= 0.0 or len(self._history) < 2:
            return None
        h = np.array(self._history, dtype=float)
        recent = h[h[:, 0] >= self.t_ms - sweep_ms - STEP_MS]
        if np.allclose(recent[:, 1:], recent[-1, 1:], atol=1e-9, rtol=0.0):
            return None  # not moving: every beam sees from the same pose
        n = self.spec.n_beams
        t = self.t_ms - sweep_ms * (n - 1 - np.arange(n)) / max(n - 1, 1)
        return np.stack([np.interp(t, h[:, 0], h[:, k]) for k in (1, 2, 3)], axis=1)

    def _emit_scan(self) -> None:
        mm, _ = self.model.scan(self.pose, self._rng, self.plate_cm, self._beam_poses())
        # a scan too wide for one frame (a URG's 682 beams) goes as $SCANP parts
        self._out += protocol.encode_scan_frames(self.seq, self.t_ms, mm.tolist())
        self.scan_poses.append(self.pose)
        self.scan_truth.append((self.seq, self.t_s, self._d.x, self._d.y, self._d.th))
        self.seq += 1

    def _control(self) -> tuple[float, float]:
        """Linear (cm/s) and angular (rad/s) velocity wanted for this step."""
        if self.mode == "drive":
            if self.t_ms >= self._drive_until_ms:
                self.mode = "idle"  # the host went quiet: stop, as a real robot's watchdog does
                return 0.0, 0.0
            return self._cmd_v, self._cmd_w
        if self.mode == "path":
            return self._pursue()
        return 0.0, 0.0

    def _pursue(self) -> tuple[float, float]:
        """Pure pursuit of the world's path with a look-ahead point."""
        P = self._path_xy  # plain floats: this runs every 10 ms step
        d = self._d
        px, py = d.x, d.y
        last = len(P) - 2
        # advance to the segment nearest the robot (never backwards)
        while self._seg < last:
            (ax, ay), (bx, by) = P[self._seg], P[self._seg + 1]
            u = ((px - ax) * (bx - ax) + (py - ay) * (by - ay)) / ((bx - ax) ** 2 + (by - ay) ** 2)
            reached = self._seg + 1 in self._sharp and math.hypot(bx - px, by - py) < CORNER_REACHED_CM
            if u < 1.0 and not reached:
                break
            self._seg += 1
        (ax, ay), (bx, by) = P[self._seg], P[self._seg + 1]
        seg_len = math.hypot(bx - ax, by - ay)
        u = ((px - ax) * (bx - ax) + (py - ay) * (by - ay)) / (seg_len * seg_len)
        u = min(max(u, 0.0), 1.0)
        # the carrot: look-ahead distance along the path from the projection
        remaining = self.lookahead
        k, s = self._seg, u * seg_len
        cx, cy = P[-1]
        while k < len(P) - 1:
            (kx, ky), (lx, ly) = P[k], P[k + 1]
            L = math.hypot(lx - kx, ly - ky)
            if s + remaining <= L:
                f = (s + remaining) / L
                cx, cy = kx + (lx - kx) * f, ky + (ly - ky) * f
                break
            if k + 1 in self._sharp:
                cx, cy = lx, ly  # the look-ahead point stops at a sharp corner until it is reached
                break
            remaining -= L - s
            s = 0.0
            k += 1
        to_end = math.hypot(P[-1][0] - px, P[-1][1] - py)
        if self._seg == last and (to_end < 1.0 or u >= 1.0):
            if self.world.path_loop and len(self.world.path) >= 2:
                # again from the last waypoint to the first, and on along the path
                wps = [(w.x_cm, w.y_cm, w.speed_cm_s) for w in self.world.path]
                self._path_xy, self._path_speed = _polyline([wps[-1][:2]], wps)
                self._sharp = _sharp_corners(self._path_xy)
                self._seg = 0
                return self._pursue()
            self.mode = "done"
            return 0.0, 0.0
        speed = min(self._path_speed[self._seg], self.max_speed)
        if self._seg == last:
            speed = min(speed, max(2.0, 1.5 * to_end))  # slow down onto the last waypoint
        dx, dy = cx - px, cy - py
        alpha = math.atan2(dy, dx) - d.th
        alpha = (alpha + math.pi) % (2.0 * math.pi) - math.pi
        if abs(alpha) > math.radians(60.0):
            return 0.0, math.copysign(self.max_omega, alpha)  # turn on the spot first
        ld = max(math.hypot(dx, dy), 1e-6)
        omega = 2.0 * speed * math.sin(alpha) / ld
        if abs(omega) > self.max_omega:
            speed *= self.max_omega / abs(omega)  # keep the curvature, slow down
            omega = math.copysign(self.max_omega, omega)
        return speed, omega

    def _integrate(self, v: float, w: float, dt: float) -> None:
        b = self.wheel_base_cm
        vl = v - w * b / 2.0
        vr = v + w * b / 2.0
        m = max(abs(vl), abs(vr))
        if m > self.max_speed:  # the motors saturate
            vl *= self.max_speed / m
            vr *= self.max_speed / m
        dl, dr = vl * dt, vr * dt
        d = self._d
        d.x, d.y, d.th = _arc(d.x, d.y, d.th, dl, dr, b)
        if self.odometry_noise > 0.0:
            nl, nr = self._odo_rng.standard_normal(2)
            dl *= 1.0 + self.odometry_noise * nl
            dr *= 1.0 + self.odometry_noise * nr
        dl, dr = self._systematic(dl, dr, b, dt)
        d.left_cm += dl
        d.right_cm += dr
        d.odo_x, d.odo_y, d.odo_th = _arc(d.odo_x, d.odo_y, d.odo_th, dl, dr, b)

    def _systematic(self, dl: float, dr: float, b: float, dt: float) -> tuple[float, float]:
        """The wheels' measured travel with the odometry's systematic errors.

        The scale error stretches both wheels; the heading drift is a
        difference of the two wheels' travel that turns the odometry's heading
        by ``drift * |distance|`` (counter-clockwise positive); a wheel slip,
        drawn at ``odometry_slip_per_s`` while the robot turns, makes one
        step's travel read ``1 + odometry_slip_fraction`` times as long. The
        encoder counts are the measured travel, so ``$ODO`` ticks and pose agree.
        """
        if self.slip_per_s > 0.0 and abs(dr - dl) / b > SLIP_TURN_RAD_S * dt:
            # only drawn while turning, from its own stream: the other draws stay put
            if self._slip_rng.random() < self.slip_per_s * dt:
                self.slips += 1
                dl *= 1.0 + self.slip_fraction
                dr *= 1.0 + self.slip_fraction
        # the drift is per metre of travel, not of the (scaled) reading: computed before the scale
        e = 0.5 * self.odometry_drift_rad_per_cm * abs(0.5 * (dl + dr)) * b
        if self.odometry_scale != 0.0:
            dl *= 1.0 + self.odometry_scale
            dr *= 1.0 + self.odometry_scale
        if e != 0.0:
            dl, dr = dl - e, dr + e
        return dl, dr


def _polyline(start, waypoints):
    """Path points from ``start`` through ``(x, y, speed)`` waypoints, without zero-length segments.

    Returns
    -------
    points : list of (x, y)
    speeds : list of float
        ``speeds[k]`` is the speed on the segment from ``points[k]`` to ``points[k + 1]``.
    """
    points = [(float(start[0][0]), float(start[0][1]))]
    speeds: list[float] = []
    for x, y, v in waypoints:
        if math.hypot(x - points[-1][0], y - points[-1][1]) > 1e-9:
            points.append((float(x), float(y)))
            speeds.append(float(v))
    return points, speeds


def _sharp_corners(points) -> frozenset:
    """Indices of the inner path points where the path turns by more than :data:`SHARP_CORNER_DEG`."""
    sharp = set()
    limit = math.cos(math.radians(SHARP_CORNER_DEG))
    for k in range(1, len(points) - 1):
        (ax, ay), (bx, by), (cx, cy) = points[k - 1], points[k], points[k + 1]
        ux, uy, vx, vy = bx - ax, by - ay, cx - bx, cy - by
        cos_turn = (ux * vx + uy * vy) / (math.hypot(ux, uy) * math.hypot(vx, vy))
        if cos_turn < limit:
            sharp.add(k)
    return frozenset(sharp)


def _arc(x: float, y: float, th: float, dl: float, dr: float, b: float):
    """Differential-drive pose update for wheel travels ``dl``, ``dr`` (midpoint heading)."""
    ds = 0.5 * (dl + dr)
    dth = (dr - dl) / b
    mid = th + 0.5 * dth
    return x + ds * math.cos(mid), y + ds * math.sin(mid), th + dth
