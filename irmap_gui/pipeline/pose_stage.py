"""The pose stage: where each scan's pose comes from, before it is mapped.

One Qt-free stage, used by the offline runs (``pipeline/offline.py``:
``irmap evaluate``, ``replay``, ``paper``, ``export``) and by the live
:class:`~irmap_gui.pipeline.pipeline.Pipeline` alike, so a map made live and
the same log mapped offline get the same poses. It wraps the tracker of
``core/pose`` (docs/pose.md) and does not map: the caller maps the scan it
returns, at the pose it carries.

API (stable)
------------
``PoseStage(settings, spec, *, has_odometry, tracker=None, start_pose=None)``
    ``settings`` is the :class:`~irmap_gui.core.settings.MapperSettings`
    (its ``pose``: ``auto | odometry | match | slam``); ``has_odometry``
    whether the source gives odometry poses (a log with ``$ODO`` frames, the
    virtual robot; not a bare scanner). ``tracker`` overrides the
    :class:`~irmap_gui.core.pose.tracker.TrackerSettings` made from ``spec``
    (:func:`stage_tracker_settings`: the sensor's ``scan_period_s``, and its
    ``sweep_s`` when deskewing). ``start_pose`` ``(x_cm, y_cm,
    theta_rad)``: the first scan's pose when it has no odometry (default the
    origin: the map's frame is then the first scan's).
``resolved_pose`` : str
    What ``auto`` became: ``odometry`` when the source has odometry, ``match``
    when it has not (docs/pose.md says why); otherwise ``settings.pose``.
``active`` : bool
    False for ``odometry``: the stage is then a pass-through (the scan comes
    back as it came, and the map is bit-identical to one made without it).
``correct(scan, mapper) -> (Scan, PoseStats)``
    The scan with its pose corrected (a new :class:`~irmap_gui.core.scan.Scan`,
    same readings), and the stats so far. ``mapper`` is the mapper the caller
    will map the scan with: its corrector and sensor mount make the end points
    that are matched (deskewed per beam over the sensor's sweep,
    ``SensorSpec.sweep_s``, under the predicted motion, when the tracker's
    ``sweep_s`` is set: ``stage_tracker_settings(spec, deskew=True)``; off by
    default, see docs/pose.md). Matching runs against
    the stage's own hit map of the corrected end points, so it does not depend
    on which mapper object is passed. A scan without odometry gets a pose
    (``match``/``slam``); with ``odometry`` it keeps ``None`` and the mapper
    skips it, as before.
``stats`` : PoseStats
    Scans, matches used in full, fallbacks by verdict with the last reason,
    the last and mean match score, the last covariance, loop closures.
``corrected_trajectory``, ``odometry_trajectory`` : (N, 3) ndarray
    One row per scan passed to :meth:`correct`, ``(x_cm, y_cm, theta_rad)``;
    odometry rows are NaN where a scan had none. After :meth:`optimise`,
    ``corrected_trajectory`` is the optimised one (``tracked_trajectory``
    keeps the online poses).
``optimise() -> (N, 3) ndarray``
    ``slam`` only (other modes return the corrected trajectory unchanged):
    finds loop closures (scan-to-submap matching) and optimises the pose
    graph with gtsam (the chain between scans is the odometry with its
    fitted scale, turn and drift errors taken out, ``odometry_errors``,
    where the source has odometry: then the graph runs even without a
    closure, since the odometry fitted over the whole run mends the
    tracker's heading); the caller then re-maps the scans from the log with the
    returned poses (:func:`~irmap_gui.pipeline.offline.map_scans` with
    ``poses=``). Slow (seconds for a long run): never on the GUI thread.
``loop_snapshot(n)``, ``loop_odometry(n)``
    Copies of the first ``n`` scans' poses, readings and odometry, for a
    loop closure in another thread or process (``pipeline/loop_job.py``).
``reset()``
    Forget everything (a new run, a seek to the start).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field

import numpy as np

from irmap_gui.core.scan import Pose, Scan
from irmap_gui.core.settings import POSES

#: What the stage can resolve ``auto`` to, and what it never is after resolution.
RESOLVED_POSES = ("odometry", "match", "slam")


def resolve_pose(pose: str, has_odometry: bool) -> str:
    """``auto`` -> ``odometry`` where the source has odometry, else ``match``; others unchanged.

    Raises
    ------
    ValueError
        ``pose`` is not one of :data:`~irmap_gui.core.settings.POSES`.
    """
    if pose not in POSES:
        raise ValueError(f"pose must be one of {', '.join(POSES)}; got {pose!r}")
    if pose == "auto":
        return "odometry" if has_odometry else "match"
    return pose


@dataclass
class PoseStats:
    """What the pose stage did so far (``as_dict`` is JSON-safe).

    Attributes
    ----------
    mode : str
        The resolved pose mode.
    scans : int
        Scans corrected (passed through, for ``odometry``).
    matched : int
        Scans whose match was used in full (verdict ``ok``).
    fallbacks : dict
        Scans by verdict where the match was not used in full
        (``first_scan``, ``poor``, ``ill_constrained``, ``no_map``,
        ``too_few_points``).
    last_verdict, last_reason : str
        The last match's verdict and why ("" when ok).
    last_score, mean_score : float
        Match score (mean likelihood-field value of the returns, 0..1); NaN
        before the first match.
    last_covariance : (3, 3) ndarray or None
        Of ``(x_cm, y_cm, theta_rad)``.
    loop_closures : int
        Loop edges found by :meth:`PoseStage.optimise`.
    skipped : int
        Scans the motion filter passed unmatched (the odometry's increment
        chained onto the last corrected pose); ``as_dict`` has it only for
        a matching mode, so an ``odometry`` run's stats read as before.
    """

    mode: str = "odometry"
    scans: int = 0
    matched: int = 0
    fallbacks: dict = field(default_factory=dict)
    last_verdict: str = ""
    last_reason: str = ""
    last_score: float = math.nan
    mean_score: float = math.nan
    last_covariance: np.ndarray | None = None
    loop_closures: int = 0
    skipped: int = 0

    def as_dict(self) -> dict:
        def num(v):
            return None if v is None or not math.isfinite(v) else round(float(v), 4)

        cov = None if self.last_covariance is None else \
            [[round(float(v), 6) for v in row] for row in np.asarray(self.last_covariance)]
        d = {"mode": self.mode, "scans": self.scans, "matched": self.matched,
             "fallbacks": dict(sorted(self.fallbacks.items())),
             "last_verdict": self.last_verdict, "last_reason": self.last_reason,
             "last_score": num(self.last_score), "mean_score": num(self.mean_score),
             "last_covariance": cov, "loop_closures": self.loop_closures}
        if self.mode != "odometry":
            d["skipped"] = self.skipped
        return d


#: The stage's tuning, chosen on benchmarks/bench_pose.py's runs (docs/pose.md):
#: a stronger pull to the prediction (Karto's penalty for leaving it) than the
#: tracker's own default; deskew off (it made tracking worse in every
#: benchmark run, though it puts a turning scan's returns on the surfaces).
STAGE_MATCH_PRIOR_WEIGHT = 0.5
STAGE_MATCH_COV_SCALE = 1.0
STAGE_DESKEW = False
#: The motion filter (match once the odometry has moved 5 cm or turned 3 deg
#: since the last match; chain it in between, and leave those scans out of
#: the hit map) and the online fit of the odometry's scale and heading
#: errors: together they took the 5 %, 2 deg/m run from F1 0.81 to 0.91 and
#: the mean over the benchmark's eight match runs (two seeds) from 0.86 to 0.90,
#: at half the matches (docs/pose.md).
STAGE_MIN_TRAVEL_CM = 5.0
STAGE_MIN_TURN_DEG = 3.0
STAGE_CALIBRATE_ODOMETRY = True
#: Without odometry, a constant-velocity Kalman filter predicts (pose, speed,
#: turn rate): it took the lecture room's run without odometry from F1 0.59 /
#: 0.44 to 0.67 / 0.70 (seeds 7 / 11; docs/pose.md, *Without odometry*).
STAGE_VELOCITY_FILTER = True
#: Without odometry, a match's weakest direction trusted less beyond 2.5 cm
#: of spread, and a scan's returns put in the hit map 10 scans later at the
#: smoothed pose: together 0.67 / 0.70 -> 0.79 / 0.87 (docs/pose.md).
STAGE_NO_ODOMETRY_WEAK_STD_CM = 2.5
STAGE_NO_ODOMETRY_HIT_LAG = 10


def stage_tracker_settings(spec, *, deskew: bool = STAGE_DESKEW):
    """The stage's :class:`~irmap_gui.core.pose.tracker.TrackerSettings` for a sensor.

    ``deskew`` spreads each scan over the sensor's sweep (``spec.sweep_s``).
    """
    from irmap_gui.core.pose.matcher import MatcherSettings
    from irmap_gui.core.pose.motion import VelocitySettings
    from irmap_gui.core.pose.tracker import TrackerSettings

    return TrackerSettings(matcher=MatcherSettings(prior_weight=STAGE_MATCH_PRIOR_WEIGHT),
                           match_cov_scale=STAGE_MATCH_COV_SCALE,
                           min_travel_cm=STAGE_MIN_TRAVEL_CM, min_turn_deg=STAGE_MIN_TURN_DEG,
                           hit_skipped=False, calibrate_odometry=STAGE_CALIBRATE_ODOMETRY,
                           velocity_filter=VelocitySettings() if STAGE_VELOCITY_FILTER else None,
                           no_odometry_weak_std_cm=STAGE_NO_ODOMETRY_WEAK_STD_CM,
                           no_odometry_hit_lag=STAGE_NO_ODOMETRY_HIT_LAG,
                           sweep_s=float(getattr(spec, "sweep_s", 0.0)) if deskew else 0.0,
                           scan_period_s=float(spec.scan_period_s))


def _with_pose(scan: Scan, pose: Pose) -> Scan:
    """``dataclasses.replace(scan, pose=pose)`` without copying the readings again.

    ``Scan.__post_init__`` copies its readings into a read-only array; the
    new scan may share that one (a copy a scan, on every scan, otherwise).
    """
    new = object.__new__(type(scan))
    new.__dict__.update(scan.__dict__)
    new.__dict__["pose"] = pose
    return new


def _pose_array(pose) -> np.ndarray:
    if pose is None:
        return np.full(3, np.nan)
    return np.array([pose.x_cm, pose.y_cm, pose.theta_rad], dtype=float)


class PoseStage:
    """The pose stage (see the module docstring for the API)."""

    def __init__(self, settings, spec, *, has_odometry: bool, tracker=None, start_pose=None):
        self.settings = settings
        self.spec = spec
        self.has_odometry = bool(has_odometry)
        self.resolved_pose = resolve_pose(settings.pose, self.has_odometry)
        self._tracker_settings = tracker
        self._start = None if start_pose is None else np.asarray(start_pose, dtype=float).reshape(3)
        self.reset()

    @property
    def active(self) -> bool:
        return self.resolved_pose != "odometry"

    def tracker_settings(self):
        """The tracker's settings: the given ones, or :func:`stage_tracker_settings` of the sensor."""
        if self._tracker_settings is not None:
            return self._tracker_settings
        return stage_tracker_settings(self.spec)

    def reset(self) -> None:
        self._tracker = None
        # flat (x, y, theta) triples: 24 bytes a scan, not an array object each
        self._odometry = array("d")
        self._corrected = array("d")
        self._ranges: list[np.ndarray] = []
        self._optimised: np.ndarray | None = None
        self._score_sum = 0.0
        self._score_n = 0
        self.closures: list = []
        self.odometry_errors = None
        self._stats = PoseStats(mode=self.resolved_pose)

    @property
    def stats(self) -> PoseStats:
        return self._stats

    def correct(self, scan: Scan, mapper) -> tuple[Scan, PoseStats]:
        """The scan with its corrected pose, and the stats (see the module docstring)."""
        st = self._stats
        st.scans += 1
        odo = _pose_array(scan.pose)
        self._odometry.extend(odo)
        if not self.active:  # a pass-through: the corrected poses are the odometry's
            return scan, st
        if self._tracker is None:
            from irmap_gui.core.pose.tracker import PoseTracker

            # the start pose is for a first scan without odometry; one with odometry
            # keeps it, or the whole map lies off by where the run began
            start = self._start if scan.pose is None else None
            self._tracker = PoseTracker(mapper, self.tracker_settings(), start, map_scans=False)
        tr = self._tracker
        tr.mapper = mapper
        step = tr.step(None if scan.pose is None else odo, scan.ranges_cm, scan.t_s)
        pose = np.asarray(step.pose, dtype=float)
        self._corrected.extend(pose[:3])
        if self.resolved_pose == "slam":
            self._ranges.append(np.asarray(scan.ranges_cm, dtype=float))
        m = step.match
        if step.skipped:
            st.skipped += 1
        elif m is None or m.verdict != "ok":
            key = "first_scan" if m is None else m.verdict
            st.fallbacks[key] = st.fallbacks.get(key, 0) + 1
        else:
            st.matched += 1
        if m is not None:
            st.last_verdict, st.last_reason = m.verdict, m.reason
            st.last_score = float(m.score)
            st.last_covariance = np.asarray(m.covariance, dtype=float).copy()
            if math.isfinite(st.last_score):
                self._score_sum += st.last_score
                self._score_n += 1
                st.mean_score = self._score_sum / self._score_n
        return _with_pose(scan, Pose(float(pose[0]), float(pose[1]), float(pose[2]))), st

    @property
    def odometry_trajectory(self) -> np.ndarray:
        return np.frombuffer(self._odometry, dtype=np.float64).reshape(-1, 3).copy()

    @property
    def tracked_trajectory(self) -> np.ndarray:
        if not self.active:
            return self.odometry_trajectory
        return np.frombuffer(self._corrected, dtype=np.float64).reshape(-1, 3).copy()

    @property
    def corrected_trajectory(self) -> np.ndarray:
        if self._optimised is not None:
            return self._optimised.copy()
        return self.tracked_trajectory

    def optimise(self, settings=None) -> np.ndarray:
        """Loop closure and pose-graph optimisation (``slam``); the poses to re-map with.

        Parameters
        ----------
        settings : LoopClosureSettings, optional
        """
        if self.resolved_pose != "slam" or self._tracker is None or len(self._corrected) < 6:
            return self.corrected_trajectory
        from irmap_gui.core.pose.loop_closure import build_graph, calibrated, find_loop_closures

        poses = self.tracked_trajectory
        points = [self._tracker.points(r) for r in self._ranges]
        closures = find_loop_closures(poses, points, settings, cell_cm=self.settings.cell_cm)
        optimised, self.odometry_errors = poses, None
        if closures or self.has_odometry:
            # the odometry's own shape between scans, its systematic errors fitted out over the
            # whole run: even without a closure it mends the tracker's heading (docs/pose.md)
            graph, self.odometry_errors = build_graph(
                poses, closures, settings, odometry=self.odometry_trajectory if self.has_odometry else None)
            if closures or calibrated(self.odometry_errors):
                optimised = graph.optimize()
        self._optimised = np.asarray(optimised, dtype=float).reshape(-1, 3)
        self.closures = list(closures)
        self._stats.loop_closures = len(self.closures)
        return self._optimised.copy()

    def loop_snapshot(self, n: int):
        """(poses (n, 3), ranges, points_of) of the first ``n`` scans for a loop closure elsewhere, or None.

        ``points_of(ranges)`` gives a scan's end points as the matcher sees
        them; the lists are copies, so the stage may go on meanwhile.
        """
        if self.resolved_pose != "slam" or self._tracker is None:
            return None
        n = min(int(n), len(self._ranges))
        return self.tracked_trajectory[:n].copy(), list(self._ranges[:n]), self._tracker.points

    def loop_odometry(self, n: int):
        """(n, 3) odometry of the first ``n`` scans for a loop closure elsewhere (a copy), or None.

        None without odometry (the graph's chain is then the tracked poses').
        """
        if self.resolved_pose != "slam" or not self.has_odometry:
            return None
        return self.odometry_trajectory[: min(int(n), len(self._ranges))].copy()
