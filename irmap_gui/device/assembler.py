"""Decoded frames -> :class:`~irmap_gui.core.scan.Scan` objects paired with poses.

The pose of a scan is the odometry interpolated at the scan's device time:
linear in x and y, on the shortest arc in theta, between the ``ODO`` frames
just before and after it. A scan newer than the latest odometry waits for
the next ``ODO`` frame, for a bounded time. Live data and replay both go
through this class, so they pair scans with the same poses.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np

from irmap_gui.core.scan import Pose, Scan
from irmap_gui.core.spec import SensorSpec
from irmap_gui.device.protocol import (
    PROTOCOL_VERSION,
    IdentityFrame,
    OdometryFrame,
    ScanFrame,
)

_HALF_U32 = 2**31

#: Sense checks (docs/protocol.md): odometry faster than this is a glitch, not motion.
MAX_SPEED_CM_S = 500.0
MAX_TURN_DEG_S = 720.0
#: A device time this far (ms) from the frame before it waits for the next frame to agree.
MAX_TIME_JUMP_MS = 10_000


def wrap_angle(a: float) -> float:
    """Angle in (-pi, pi]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def interpolate_pose(t0: float, p0: tuple, t1: float, p1: tuple, t: float) -> Pose:
    """Pose at time t between (t0, p0) and (t1, p1); p = (x_cm, y_cm, theta_rad).

    Linear in x and y, shortest arc in theta; exact at the ends.
    """
    if t1 == t0:
        f = 0.0
    else:
        f = (t - t0) / (t1 - t0)
    dth = wrap_angle(p1[2] - p0[2])
    return Pose(p0[0] + f * (p1[0] - p0[0]),
                p0[1] + f * (p1[1] - p0[1]),
                wrap_angle(p0[2] + f * dth))


@dataclass
class AssemblerStats:
    """Counters of a :class:`ScanAssembler`.

    Attributes
    ----------
    scans : int
        Scans emitted.
    dropped : int
        Scans missing from sequence gaps (``seq`` jumped forward).
    out_of_order : int
        Scans discarded because their ``seq`` was not after the previous one.
    unusable : Counter
        Frames not used, by reason: ``beam_mismatch``, ``odometry_out_of_order``,
        ``pose_jump`` (a scan whose pose comes from an odometry step faster than
        :data:`MAX_SPEED_CM_S` or :data:`MAX_TURN_DEG_S`: skipped), ``time_jump``
        (a ``SCAN`` or ``ODO`` whose time stamp is more than
        :data:`MAX_TIME_JUMP_MS` from both the frame before and the frame after it).
    without_pose : int
        Scans emitted with ``pose=None`` (no odometry near their time).
    held_poses : int
        Scans given the nearest odometry pose instead of an interpolated one.
    restarts : int
        Device restarts seen (an ``ID`` frame, or seq and time jumping back).
    """

    scans: int = 0
    dropped: int = 0
    out_of_order: int = 0
    unusable: collections.Counter = field(default_factory=collections.Counter)
    without_pose: int = 0
    held_poses: int = 0
    restarts: int = 0
    odometry: int = 0

    def as_dict(self) -> dict:
        return {
            "scans": self.scans,
            "dropped": self.dropped,
            "out_of_order": self.out_of_order,
            "unusable": dict(sorted(self.unusable.items())),
            "without_pose": self.without_pose,
            "held_poses": self.held_poses,
            "restarts": self.restarts,
            "odometry": self.odometry,
        }


class ScanAssembler:
    """Pairs ``SCAN`` frames with poses from ``ODO`` frames.

    Parameters
    ----------
    spec : SensorSpec
        The configured sensor; scans with another beam count are unusable.
    max_wait_ms : int
        How long (device time, measured by later frames) a scan waits for the
        odometry frame after it.
    max_pending : int
        At most this many scans wait at once (bounded memory).
    hold_ms : int
        A scan outside the odometry span takes the nearest odometry pose if it
        is at most this far in time; otherwise its pose is None.

    Notes
    -----
    Feed frames in arrival order with :meth:`push`; at the end of the stream
    (disconnect, end of log) call :meth:`flush` to get the scans still waiting.
    """

    def __init__(self, spec: SensorSpec, *, max_wait_ms: int = 500,
                 max_pending: int = 8, hold_ms: int = 250,
                 max_speed_cm_s: float = MAX_SPEED_CM_S, max_turn_deg_s: float = MAX_TURN_DEG_S,
                 max_time_jump_ms: int = MAX_TIME_JUMP_MS):
        self.spec = spec
        self.max_speed_cm_s = float(max_speed_cm_s)
        self.max_turn_rad_s = math.radians(float(max_turn_deg_s))
        self.max_time_jump_ms = int(max_time_jump_ms)
        self.max_wait_ms = int(max_wait_ms)
        self.max_pending = int(max_pending)
        self.hold_ms = int(hold_ms)
        self.stats = AssemblerStats()
        self.identity: IdentityFrame | None = None
        #: Human-readable notes about the device (protocol or layout mismatch).
        self.problems: list[str] = []
        # (t_ms, (x, y, th), jumped): jumped = reached by an implausibly fast step
        self._odo: collections.deque = collections.deque(maxlen=64)
        self._pending: collections.deque = collections.deque()        # (frame, host_t, tag)
        self._last_seq: int | None = None
        self._last_t: int | None = None   # newest device time of any frame
        self._odo_seen = False
        self._prev_t: int | None = None   # device time of the last frame taken
        self._suspect: tuple | None = None  # (frame, host_t, tag) far in time from the one before
        self._scan_since_id = False  # a SCAN was taken since the last ID frame

    # -- state (for replay checkpoints) ------------------------------------
    def get_state(self) -> dict:
        """A copy of everything but the stats (scans and frames are immutable)."""
        return {
            "identity": self.identity,
            "odo": list(self._odo),
            "pending": list(self._pending),
            "last_seq": self._last_seq,
            "last_t": self._last_t,
            "odo_seen": self._odo_seen,
            "prev_t": self._prev_t,
            "suspect": self._suspect,
            "scan_since_id": self._scan_since_id,
        }

    def set_state(self, state: dict) -> None:
        self.identity = state["identity"]
        self._odo = collections.deque(state["odo"], maxlen=64)
        self._pending = collections.deque(state["pending"])
        self._last_seq = state["last_seq"]
        self._last_t = state["last_t"]
        self._odo_seen = state["odo_seen"]
        self._prev_t = state.get("prev_t")
        self._suspect = state.get("suspect")
        self._scan_since_id = state.get("scan_since_id", False)

    def restart(self) -> None:
        """Forget odometry and sequence state (the device restarted or reconnected)."""
        self._odo.clear()
        self._last_seq = None
        self._last_t = None
        self._odo_seen = False
        self._prev_t = None

    # -- frames ------------------------------------------------------------
    def push(self, frame, host_t_s: float = float("nan")) -> list[Scan]:
        """Take one decoded frame; return the scans it completes (arrival order)."""
        return [s for s, _ in self.push_tagged(frame, host_t_s)]

    def push_tagged(self, frame, host_t_s: float = float("nan"), tag=None) -> list[tuple]:
        """Like :meth:`push`, with ``tag`` carried along each scan: [(Scan, tag)]."""
        if isinstance(frame, (ScanFrame, OdometryFrame)):
            return self._timed(frame, host_t_s, tag)
        if isinstance(frame, IdentityFrame):
            return self._identity(frame)
        return []  # ACK and CMD carry nothing for mapping

    def flush(self) -> list[tuple]:
        """Emit every waiting scan with the best pose known now: [(Scan, tag)]."""
        if self._suspect is not None:  # no frame after it to vouch for its time
            self._dropped_suspect(self._suspect[0])
            self._suspect = None
        out = []
        while self._pending:
            done = self._emit(*self._pending.popleft())
            if done is not None:
                out.append(done)
        return out

    def flush_scans(self) -> list[Scan]:
        return [s for s, _ in self.flush()]

    # -- internals ---------------------------------------------------------
    def _timed(self, frame, host_t: float, tag) -> list:
        """A SCAN or ODO frame, after the time-stamp check.

        A time stamp more than ``max_time_jump_ms`` from the frame before is
        put aside, not taken: the next frame decides. If that one agrees with
        it (a real gap, or the device restarted) it is taken; if it agrees
        with the time before, it was one wild stamp and is dropped. Nothing
        waits behind the suspect, and the device time is not moved by it.
        """
        t = frame.t_ms
        out: list = []
        suspect, self._suspect = self._suspect, None
        if suspect is not None:
            if abs(t - suspect[0].t_ms) <= self.max_time_jump_ms:
                out.extend(self._take(*suspect))
                back = self._last_t is not None and suspect[0].t_ms < self._last_t
                if back:  # the time base moved back (a restart the checks did not see)
                    self._last_t = suspect[0].t_ms
                return out + self._take(frame, host_t, tag)
            self._dropped_suspect(suspect[0])
        if self._prev_t is not None and abs(t - self._prev_t) > self.max_time_jump_ms:
            self._suspect = (frame, host_t, tag)
            return out
        return out + self._take(frame, host_t, tag)

    def _dropped_suspect(self, frame) -> None:
        self.stats.unusable["time_jump"] += 1
        if isinstance(frame, ScanFrame) and self._last_seq is not None:
            step = (frame.seq - self._last_seq) % 2**32
            if 0 < step < _HALF_U32:
                self._last_seq = frame.seq  # counted here, not again as a sequence gap

    def _take(self, frame, host_t: float, tag) -> list:
        out = self._scan(frame, host_t, tag) if isinstance(frame, ScanFrame) else self._odometry(frame)
        self._prev_t = frame.t_ms
        return out

    def _identity(self, frame: IdentityFrame) -> list:
        out = self.flush()
        # the same identity again with no scan since is an idle device saying who it
        # is (docs/protocol.md), not a restart; a restart that streams again shows anyway
        if self._scan_since_id or (self.identity is not None and frame != self.identity):
            self.stats.restarts += 1
        self._scan_since_id = False
        self.restart()
        self.identity = frame
        self.problems = []
        if frame.protocol > PROTOCOL_VERSION:
            self.problems.append(f"the device speaks protocol version {frame.protocol}; "
                                 f"this irmap knows version {PROTOCOL_VERSION}")
        if frame.n_beams != self.spec.n_beams:
            self.problems.append(f"the device reports {frame.n_beams} beams; the configured "
                                 f"sensor {self.spec.model} has {self.spec.n_beams}")
        else:
            # the mapper places beams by the spec: the device's angles must agree
            ours = np.rad2deg(self.spec.beam_angles_rad)
            theirs = np.rad2deg(frame.beam_angles_rad)
            worst = float(np.max(np.abs(ours - theirs)))
            # the wire's whole milli-degrees: each step may be half of one off, summed over a wide fan
            if worst > max(0.05, 0.0005 * frame.n_beams):
                self.problems.append(
                    f"the device's beams (from {theirs[0]:.2f} deg in {frame.step_mdeg / 1000:.3f} "
                    f"deg steps) differ from the sensor spec (from {ours[0]:.2f} deg in "
                    f"{self.spec.angular_step_deg:.3f} deg steps) by up to {worst:.2f} deg")
        return out

    def _odometry(self, frame: OdometryFrame) -> list:
        t = frame.t_ms
        if self._odo and t < self._odo[-1][0]:
            if self._odo[-1][0] - t > 1000:
                # device time went far back: the device restarted without an ID frame
                out = self.flush()
                self.stats.restarts += 1
                self.restart()
                self._add_odo(frame)
                return out
            self.stats.unusable["odometry_out_of_order"] += 1
            return []
        self._add_odo(frame)
        return self._release()

    def _add_odo(self, frame: OdometryFrame) -> None:
        self.stats.odometry += 1
        self._odo_seen = True
        pose = (frame.x_mm / 10.0, frame.y_mm / 10.0, math.radians(frame.theta_mdeg / 1000.0))
        if self._odo and self._odo[-1][0] == frame.t_ms:
            # a repeat at the same time: the newest wins, judged against the sample before
            before = self._odo[-2] if len(self._odo) > 1 else None
            self._odo[-1] = (frame.t_ms, pose, self._jumped(before, frame.t_ms, pose))
        else:
            before = self._odo[-1] if self._odo else None
            self._odo.append((frame.t_ms, pose, self._jumped(before, frame.t_ms, pose)))
        self._note_time(frame.t_ms)

    def _jumped(self, before, t_ms: int, pose: tuple) -> bool:
        """True when reaching ``pose`` from the sample ``before`` is faster than a robot moves."""
        if before is None:
            return False
        dt = max(t_ms - before[0], 1) / 1000.0
        step = math.hypot(pose[0] - before[1][0], pose[1] - before[1][1])
        turn = abs(wrap_angle(pose[2] - before[1][2]))
        return step > self.max_speed_cm_s * dt or turn > self.max_turn_rad_s * dt

    def _note_time(self, t_ms: int) -> None:
        if self._last_t is None or t_ms > self._last_t:
            self._last_t = t_ms

    def _scan(self, frame: ScanFrame, host_t: float, tag) -> list:
        expected_beams = self.identity.n_beams if self.identity is not None else self.spec.n_beams
        if frame.n_beams != expected_beams or frame.n_beams != self.spec.n_beams:
            self.stats.unusable["beam_mismatch"] += 1
            return []
        out: list = []
        if self._last_seq is not None:
            step = (frame.seq - self._last_seq) % 2**32
            if step == 0 or step >= _HALF_U32:
                if self._last_t is not None and self._last_t - frame.t_ms > 1000:
                    out.extend(self.flush())  # seq and time went back: a restart
                    self.stats.restarts += 1
                    self.restart()
                else:
                    self.stats.out_of_order += 1
                    return []
            elif step > 1:
                self.stats.dropped += step - 1
        self._last_seq = frame.seq
        self._scan_since_id = True
        self._note_time(frame.t_ms)
        self._pending.append((frame, host_t, tag))
        out.extend(self._release())
        return out

    def _release(self) -> list:
        """Emit waiting scans whose odometry is there, or whose wait is over."""
        out = []
        while self._pending:
            frame, host_t, tag = self._pending[0]
            have_after = self._odo and self._odo[-1][0] >= frame.t_ms
            waited_out = (self._last_t is not None
                          and self._last_t - frame.t_ms > self.max_wait_ms)
            if not (have_after or waited_out or not self._odo_seen
                    or len(self._pending) > self.max_pending):
                break
            self._pending.popleft()
            done = self._emit(frame, host_t, tag)
            if done is not None:
                out.append(done)
        return out

    def _pose_at(self, t: int) -> tuple[Pose | None, bool, bool]:
        """(pose, held, jumped) at device time t from the odometry history.

        ``jumped``: the pose comes from a sample reached by an implausible step
        (the sample itself, or the later end of the interpolation).
        """
        odo = self._odo
        if not odo:
            return None, False, False
        if odo[0][0] <= t <= odo[-1][0]:
            # the bracket: the last sample at or before t and the first after
            for k in range(len(odo) - 1, -1, -1):
                if odo[k][0] <= t:
                    break
            t0, p0, j0 = odo[k]
            if t0 == t or k == len(odo) - 1:
                return Pose(*p0[:2], wrap_angle(p0[2])), False, j0
            t1, p1, j1 = odo[k + 1]
            return interpolate_pose(t0, p0, t1, p1, t), False, j1
        near_t, near_p, near_j = odo[0] if t < odo[0][0] else odo[-1]
        if abs(near_t - t) <= self.hold_ms:
            return Pose(near_p[0], near_p[1], wrap_angle(near_p[2])), True, near_j
        return None, False, False

    def _emit(self, frame: ScanFrame, host_t: float, tag) -> tuple | None:
        pose, held, jumped = self._pose_at(frame.t_ms)
        if jumped:
            self.stats.unusable["pose_jump"] += 1
            return None
        if pose is None:
            self.stats.without_pose += 1
        elif held:
            self.stats.held_poses += 1
        self.stats.scans += 1
        scan = Scan(frame.seq, frame.t_ms / 1000.0, frame.ranges_cm(), pose, host_t)
        # keep only the odometry still needed: the last sample at or before this scan
        while len(self._odo) > 2 and self._odo[1][0] <= frame.t_ms:
            self._odo.popleft()
        return scan, tag
