"""What every log reader gives: the scans of a file, held in memory, behind the replay interface.

A foreign log (CARMEN, ROS 2 bag, MCAP) is read whole once into a
:class:`ScanTable` (one row a scan: its ranges in one array, its times and
pose in another; a :class:`~irmap_gui.core.scan.Scan` is made when asked
for, so a scan costs its numbers, not a few objects); :class:`ReadLog` then
answers as a :class:`~irmap_gui.store.replay.Replay` does (``n_scans``,
``scan(i)``, ``iter_scans``, ``host_times``, ``problems``, ``summary()``),
so replay, seeks, re-maps, sessions and exports take it unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from irmap_gui.core.scan import Pose, Scan
from irmap_gui.core.spec import MountPose, SensorSpec
from irmap_gui.errors import UserError

#: The sigma(d) polynomial used for a scanner a file describes only by its
#: layout: a flat 1.25 cm, about the LMS200's (the CARMEN datasets' scanner).
LASER_SIGMA = (0.0, 0.0, 1.25)
#: R_max (cm) of a scanner a file describes only by its layout: the LMS200
#: profile's mapping range, or the scanner's own maximum where that is shorter.
LOG_R_MAX_CM = 800.0
#: The profile name of such a scanner.
LOG_SENSOR_NAME = "log"


class LogReadError(UserError):
    """A file that cannot be read as a log at all (nothing before the damage to keep)."""


@dataclass(frozen=True)
class ReadProblem:
    """A place in a file that could not be read; what came before it is kept."""

    path: str
    where: str          # "line 12", "record 7", "message 40 on /scan"
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.where}: {self.message}"


def spec_from_layout(model: str, n_beams: int, first_rad: float, step_rad: float, *,
                     min_range_cm: float, max_range_cm: float, period_s: float,
                     mount: MountPose = MountPose(0.0, 0.0, 0.0)) -> SensorSpec:
    """A :class:`SensorSpec` for ``n_beams`` beams from ``first_rad`` in ``step_rad`` steps.

    ``SensorSpec`` lays its beams symmetrically about the sensor's heading; a
    layout that is not (a LaserScan from -100 to +130 degrees) is the same
    symmetric fan turned by its centre angle, so that angle goes into the
    mounting pose and every beam keeps its true direction.
    """
    if n_beams < 1:
        raise ValueError("a scan needs at least one beam")
    if not (math.isfinite(step_rad) and step_rad > 0):
        raise ValueError(f"beam step {step_rad!r} rad must be a positive number")
    centre = first_rad + step_rad * (n_beams - 1) / 2.0
    # a laser: its readings need no corrector, and it maps to its own range
    # (not the PB9-01's defaults, which a bare SensorSpec has)
    return SensorSpec(model=model, n_beams=int(n_beams), angular_step_deg=math.degrees(step_rad),
                      min_range_cm=float(min_range_cm), max_range_cm=float(max_range_cm),
                      scan_period_s=float(period_s),
                      mount=MountPose(mount.x_cm, mount.y_cm, mount.theta_rad + centre),
                      sigma_coeffs=LASER_SIGMA, name=LOG_SENSOR_NAME, corrector="identity",
                      r_max_cm=min(float(max_range_cm), LOG_R_MAX_CM),
                      sweep_s=float(period_s), sweep_time_s=float(period_s))


def first_beam_rad(spec: SensorSpec) -> float:
    """The angle of beam 0 in the robot frame's heading convention (mount turn included)."""
    return float(spec.beam_angles_rad[0]) + spec.mount.theta_rad


def interpolate_poses(t_pose: np.ndarray, poses: np.ndarray, t: float) -> Pose | None:
    """The pose at ``t`` between the odometry samples around it (shortest arc); None outside."""
    n = len(t_pose)
    if n == 0 or not (t_pose[0] <= t <= t_pose[-1]):
        return None
    k = int(np.searchsorted(t_pose, t, side="left"))
    if t_pose[k] == t:
        x, y, th = poses[k]
        return Pose(float(x), float(y), float(th))
    t0, t1 = t_pose[k - 1], t_pose[k]
    a = (t - t0) / (t1 - t0)
    p0, p1 = poses[k - 1], poses[k]
    dth = math.atan2(math.sin(p1[2] - p0[2]), math.cos(p1[2] - p0[2]))
    return Pose(float(p0[0] + a * (p1[0] - p0[0])), float(p0[1] + a * (p1[1] - p0[1])),
                float(p0[2] + a * dth))


#: Rows a :class:`TableBuilder` allocates at a time.
_CHUNK = 4096
#: The columns of a scan's row besides its ranges.
_SEQ, _T, _HOST, _HAS_POSE, _X, _Y, _TH = range(7)


class TableBuilder:
    """Rows of numbers appended one at a time into arrays of :data:`_CHUNK` rows.

    Ranges are kept in the units the file gives them (``scale`` turns them
    into cm on access): float32 while every value given is exactly a
    float32 (a LaserScan's), float64 from the first that is not; so a scan
    gives back exactly the floats it would have had held as a ``Scan``.
    """

    def __init__(self, width: int, dtype=np.float32):
        self.width, self.dtype = int(width), np.dtype(dtype)
        self.chunks: list[np.ndarray] = []
        self.n = 0

    def append(self, row) -> None:
        k = self.n % _CHUNK
        if k == 0:
            self.chunks.append(np.empty((_CHUNK, self.width), dtype=self.dtype))
        row = np.asarray(row, dtype=float)
        if self.dtype != np.float64:
            narrow = row.astype(self.dtype)
            if not np.array_equal(narrow, row, equal_nan=True):
                # float32 -> float64 is exact: what is kept so far stays as given
                self.dtype = np.dtype(np.float64)
                self.chunks = [c.astype(np.float64) for c in self.chunks]
        self.chunks[-1][k] = row
        self.n += 1

    def array(self) -> np.ndarray:
        """The rows as one (n, width) array (the chunks are released)."""
        out = np.empty((self.n, self.width), dtype=self.dtype)
        at = 0
        while self.chunks:
            c = self.chunks.pop(0)
            m = min(_CHUNK, self.n - at)
            out[at:at + m] = c[:m]
            at += m
        return out


class ScanTable:
    """Scans held as arrays, one row a scan; ``table[i]`` makes the :class:`Scan`.

    Parameters
    ----------
    rows : (n, 7) ndarray of float64
        seq, t_s, host_t_s, has pose (1/0), x_cm, y_cm, theta_rad.
    ranges : (n, n_beams) ndarray of float32 or float64
        In the file's units; times ``scale`` they are the cm a Scan holds.
    """

    def __init__(self, rows: np.ndarray, ranges: np.ndarray, scale: float = 1.0):
        self.rows, self.ranges, self.scale = rows, ranges, float(scale)
        for a in (self.rows, self.ranges):
            a.setflags(write=False)

    @classmethod
    def from_scans(cls, scans, n_beams: int):
        """The table of a list of scans; a list whose scans differ in width is kept as it is."""
        scans = list(scans)
        if any(len(s.ranges_cm) != n_beams for s in scans):
            return scans
        rows = TableBuilder(7, np.float64)
        ranges = TableBuilder(n_beams, np.float64)
        for s in scans:
            p = s.pose
            rows.append((s.seq, s.t_s, s.host_t_s, p is not None, *(
                (p.x_cm, p.y_cm, p.theta_rad) if p is not None else (np.nan,) * 3)))
            ranges.append(s.ranges_cm)
        return cls(rows.array(), ranges.array())

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> Scan:
        r = self.rows[i]
        cm = self.ranges[i].astype(np.float64)
        if self.scale != 1.0:
            cm *= self.scale
        pose = Pose(float(r[_X]), float(r[_Y]), float(r[_TH])) if r[_HAS_POSE] else None
        return Scan(int(r[_SEQ]), float(r[_T]), cm, pose, float(r[_HOST]))

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    @property
    def host_times(self) -> np.ndarray:
        return np.array(self.rows[:, _HOST], dtype=float)

    @property
    def nbytes(self) -> int:
        return self.rows.nbytes + self.ranges.nbytes


@dataclass
class ReadLog:
    """A log read whole: its scans, its sensor, what could not be read.

    Attributes
    ----------
    path : Path
    format : str
        ``carmen``, ``rosbag2`` or ``mcap``.
    spec : SensorSpec
        The sensor as the file describes it (or as ``--sensor`` named it).
    scans : ScanTable (or a list of Scan, which it becomes)
    problems : list of ReadProblem
        Damage found; reading stopped at a truncation, skipped a bad line.
    meta : dict
        What the file tells besides scans (topics, CARMEN ``PARAM``\\ s).
    """

    path: Path
    format: str
    spec: SensorSpec
    scans: list = field(default_factory=list)
    problems: list = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    records: int = 0
    without_pose: int = 0

    # the parts of the Replay interface the commands and the pipeline read
    events: list = field(default_factory=list)
    device_problems: list = field(default_factory=list)
    identity = None

    def __post_init__(self):
        self.path = Path(self.path)
        if not isinstance(self.scans, ScanTable):
            self.scans = ScanTable.from_scans(self.scans, self.spec.n_beams)
        if isinstance(self.scans, ScanTable):
            self.scan_host_times = self.scans.host_times
        else:
            self.scan_host_times = np.array([s.host_t_s for s in self.scans], dtype=float)
        self.scan_host_times.setflags(write=False)

    @property
    def n_scans(self) -> int:
        return len(self.scans)

    def __len__(self) -> int:
        return len(self.scans)

    def scan(self, i: int) -> Scan:
        n = len(self.scans)
        j = int(i) + n if int(i) < 0 else int(i)
        if not 0 <= j < n:
            raise IndexError(f"scan index {i} outside 0..{n - 1} of {self.path}")
        return self.scans[j]

    __getitem__ = scan

    def iter_scans(self, start: int = 0, stop: int | None = None):
        for i in range(*slice(start, stop).indices(len(self.scans))):
            yield self.scans[i]

    @property
    def host_times(self) -> np.ndarray:
        return self.scan_host_times

    @property
    def duration_s(self) -> float:
        t = self.scan_host_times
        return float(t[-1] - t[0]) if t.size >= 2 and np.isfinite(t[[0, -1]]).all() else 0.0

    @property
    def bad_frames(self) -> int:
        return len(self.problems)

    def events_named(self, name: str) -> list:
        return []

    def close(self) -> None:
        pass

    def irlog_bytes(self) -> bytes:
        """The scans as an ``.irlog`` (what a session of this log keeps: one log format inside)."""
        import tempfile

        from irmap_gui.store.readers.to_irlog import write_irlog

        with tempfile.TemporaryDirectory(prefix="irmap-convert-") as d:
            out = Path(d) / "log.irlog"
            write_irlog(self, out)
            return out.read_bytes()

    def summary(self) -> dict:
        """The keys of :meth:`Replay.summary`, filled from this file, plus format and sensor."""
        return {
            "path": str(self.path),
            "format": self.format,
            "sensor": sensor_summary(self.spec),
            "scans": self.n_scans,
            "bad_frames": len(self.problems),
            "bad_frames_by_reason": {"unreadable": len(self.problems)} if self.problems else {},
            "frames": {"records": self.records},
            "garbage_bytes": 0,
            "dropped_scans": 0,
            "out_of_order_scans": 0,
            "unusable_frames": {},
            "scans_without_pose": self.without_pose,
            "log_seconds": self.duration_s,
            "log_problems": [str(p) for p in self.problems],
            "device_problems": list(self.device_problems),
        }


def sensor_summary(spec: SensorSpec) -> dict:
    """The sensor as JSON: its model and beam layout (robot frame) and range limits."""
    return {"name": spec.name, "model": spec.model, "n_beams": spec.n_beams,
            "first_beam_deg": round(math.degrees(first_beam_rad(spec)), 6),
            "step_deg": round(spec.angular_step_deg, 6),
            "min_range_cm": spec.min_range_cm, "max_range_cm": spec.max_range_cm,
            "scan_period_s": spec.scan_period_s}


def spec_to_dict(spec: SensorSpec) -> dict:
    """Every field of a spec as JSON (an ``.irlog`` header's ``sensor``): read back exactly.

    The fields of the first version, and under ``profile`` the whole sensor
    profile (docs/sensors.md): its name, R_max, default corrector and reading
    rules, which a replay of the file maps with.
    """
    from irmap_gui.core.sensors import spec_to_dict as profile_dict

    return {"model": spec.model, "n_beams": spec.n_beams,
            "angular_step_deg": spec.angular_step_deg, "min_range_cm": spec.min_range_cm,
            "max_range_cm": spec.max_range_cm, "scan_period_s": spec.scan_period_s,
            "mount": {"x_cm": spec.mount.x_cm, "y_cm": spec.mount.y_cm,
                      "theta_rad": spec.mount.theta_rad},
            "sigma_coeffs": list(spec.sigma_coeffs), "profile": profile_dict(spec)}


def spec_from_dict(d: dict, where: str) -> SensorSpec:
    """The spec :func:`spec_to_dict` wrote; ``where`` names the file in the error.

    A header of the first version (no ``profile``) gives the spec it gave then.
    """
    if isinstance(d, dict) and "profile" in d:
        from irmap_gui.core.sensors import SensorProfileError
        from irmap_gui.core.sensors import spec_from_dict as from_profile

        try:
            return from_profile(d["profile"], f"{where}: field 'sensor.profile'")
        except SensorProfileError as exc:
            raise LogReadError(str(exc)) from None
    try:
        m = d["mount"]
        spec = SensorSpec(model=str(d["model"]), n_beams=int(d["n_beams"]),
                          angular_step_deg=float(d["angular_step_deg"]),
                          min_range_cm=float(d["min_range_cm"]),
                          max_range_cm=float(d["max_range_cm"]),
                          scan_period_s=float(d["scan_period_s"]),
                          mount=MountPose(float(m["x_cm"]), float(m["y_cm"]), float(m["theta_rad"])),
                          sigma_coeffs=tuple(float(c) for c in d["sigma_coeffs"]))
        if len(spec.sigma_coeffs) != 3 or not 1 <= spec.n_beams <= 10000:
            raise ValueError("3 sigma coefficients and 1 to 10000 beams expected")
        spec.mount.validate()
        return spec
    except (KeyError, TypeError, ValueError) as exc:
        raise LogReadError(f"{where}: field 'sensor' is malformed ({exc})") from None
