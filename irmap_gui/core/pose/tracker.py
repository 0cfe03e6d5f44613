"""Online pose tracking: odometry predicts, the scan-to-map match corrects.

For every scan the tracker takes the odometry increment since the last scan
(``odom_prev⁻¹ ∘ odom_now``), applies it to the last corrected pose (the
prediction, the match's prior), matches the scan against the map built so
far, lets the gate decide what of the match to keep, maps the scan at the
resulting pose and returns it with the match's score, covariance and
verdict. Without odometry (a pose of None) the prediction repeats the last
corrected motion.

The first scan is mapped at its odometry pose (or the given start pose): it
defines the map's frame.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from irmap_gui.core import kernels
from irmap_gui.core.pose import deskew, se2
from irmap_gui.core.pose.correlative import beam_end_points
from irmap_gui.core.pose.fusion import AdaptiveFusion, AdaptiveSettings
from irmap_gui.core.pose.motion import VelocityFilter, VelocitySettings
from irmap_gui.core.pose.matcher import HitMap, MatcherSettings, MatchResult, match_points
from irmap_gui.core.pose.surface import SurfaceMap, point_sigma_cm, refine as refine_on_surfaces


@dataclass(frozen=True)
class TrackerSettings:
    """Attributes
    ----------
    matcher : MatcherSettings
    sweep_s : float
        The sensor's sweep time (s); 0 = no deskew. Each beam's pose is
        interpolated over the sweep under the predicted motion.
    sweep_direction : {1, -1}
        1: beam 0 is measured first.
    scan_period_s : float
        Time between scans when no time stamps are given (s).
    map_source : {"hits", "occupancy"}
        What the scans are matched against: ``hits`` (default), the corrected
        end points of the scans so far (:class:`HitMap`), whose ridge lies on
        the surfaces; ``occupancy``, the mapper's grid, whose occupied layer
        lies half a cell behind them (see :class:`HitMap`).
    fuse : bool
        Weigh the match against the prediction by their covariances (a
        Kalman update: the prediction's covariance grows with the odometry's
        error model, the match's is the matcher's), instead of taking the
        match as it is. Over one scan the odometry is far better than a
        match of a few dozen returns; over metres it is far worse.
    odom_scale_std, odom_drift_std_deg_per_m, odom_turn_std : float
        The odometry's error model: standard deviation of the distance error
        (fraction of the distance), of the heading error per metre driven
        (deg/m), and of the heading error per radian turned (fraction).
    match_cov_scale : float
        The matcher's covariance is multiplied by this in the update.
    min_score_without_odometry : float
        Without odometry a match the gate calls ``poor`` for its score alone
        is still used when it scores at least this: the prediction is then
        only a guess, and while the map is one or two scans old even a right
        match scores below the gate's ``min_score`` (kept at the prediction,
        the first scans of a run that starts moving build a map a few cm off,
        and every later match agrees with it).
    velocity_smoothing : float
        Without odometry the predicted motion is an exponential average of
        the corrected motions, the last one weighted ``1 - velocity_smoothing``.
    min_travel_cm, min_turn_deg : float
        The motion filter (slam_toolbox's ``minimum_travel_distance`` and
        ``minimum_travel_heading``, Cartographer's motion filter): with
        odometry, a scan is matched only once the odometry has moved at
        least this far, or turned at least this much, since the last matched
        scan; in between the odometry's increment is chained onto the last
        corrected pose and the scan is not matched. Over a few centimetres
        odometry is far better than a match, whose own error would otherwise
        be added scan after scan; and most scans cost no match. 0 and 0:
        every scan is matched.
    calibrate_odometry : bool
        Learn the odometry's systematic errors as the run goes, and take
        them out of every increment before it predicts: a distance scale
        and a heading error per metre driven and per radian turned, fitted
        (least squares, forgetting over ``calibration_length_cm`` of travel)
        to the corrected motion from one matched scan to the next against
        the odometry's over the same span (the scans the motion filter
        passed lie inside it). A scale error
        or a steady heading drift is not random: the filter would otherwise
        correct it only after the match has seen it, scan after scan, a lag
        the map keeps.
    calibrate_turn : bool
        Fit the heading error per radian turned too (default); False fits
        the distance scale and the drift per metre alone (docs/pose.md:
        without deskew in the tracker, a turning scan's sweep makes matches
        lag the turn, and the fit takes that for a turn error).
    calibration_length_cm : float
        Travel (cm; a radian turned counts as ``calibration_turn_cm``) over
        which old increments are forgotten.
    calibration_turn_cm : float
        How much travel a radian turned counts as in the forgetting.
    calibration_prior_cm : float
        The weight of the prior that the odometry is exact: as much as this
        much travel (and a radian turned) showing no error.
    adaptive : AdaptiveSettings or None
        With odometry, fuse by :class:`~irmap_gui.core.pose.fusion.AdaptiveFusion`
        instead (``fuse``, the odometry error model, ``match_cov_scale`` and
        the calibration are then not used): the odometry's scale, turn
        scale and heading drift in the filter's state, the match and
        process noise learnt from the matches. None (default, and the pose
        stage's): the fixed model, which does better on the benchmark
        (docs/pose.md says why).
    velocity_filter : VelocitySettings or None
        Without odometry, predict by a constant-velocity Kalman filter
        (:mod:`~irmap_gui.core.pose.motion`: pose, forward speed and turn
        rate), corrected by each match along the directions it constrains,
        instead of repeating the smoothed last motion (``velocity_smoothing``).
        None: the smoothed last motion. Runs with odometry do not use it.
    surface : bool
        Refine every match point-to-line on the surfaces' local lines
        (:mod:`~irmap_gui.core.pose.surface`), as the maximum a posteriori
        pose under the prediction and its covariance; this replaces the
        Kalman update, and the refinement's covariance becomes the pose's.
        A match whose returns find fewer than ``surface_min_used`` lines
        falls back to the update.
    surface_min_used : int
    surface_patch_cells, surface_min_count, surface_max_ratio : see :func:`~irmap_gui.core.pose.surface.refine`
    surface_cov_scale : float
        The returns' variances in the refinement are multiplied by this (> 1
        trusts the prediction more: the returns of one scan are not
        independent of the map they are matched against).
    deadband_deg, deadband_cm : float
        With ``fuse``: keep the pose at the prediction until the Kalman
        corrections, smoothed exponentially (``deadband_smoothing`` the
        past's weight), add up to more than this in heading or in
        translation, and apply only the excess. 0 and 0 (default): every
        correction is applied. Measured, not the stage's: it keeps exact
        odometry exact but lets a slow drift through (docs/pose.md, *A dead
        band on the correction*).
    deadband_smoothing : float
    hit_skipped : bool
        Count the end points of the scans the motion filter passes (at their
        chained poses) in the hit map too; False leaves them out, and their
        range correction with them.
    no_odometry_weak_std_cm, no_odometry_weak_power : float
        Without odometry (the velocity filter's update), a match's weakest
        translation direction is trusted less than its covariance says:
        where its standard deviation s exceeds ``no_odometry_weak_std_cm``,
        its variance is multiplied by ``(s / no_odometry_weak_std_cm) **
        no_odometry_weak_power``. A view that fixes a direction poorly (a
        short face, one wall and the end of another) is drawn along it
        towards the part of the map seen before; so weighted, the speed along
        it stays the motion's. 0: the covariance as it is.
    no_odometry_hit_lag : int
        Without odometry, a scan's end points go into the hit map this many
        scans later, at its pose as the filter smooths it with the matches
        since (:meth:`~irmap_gui.core.pose.motion.VelocityFilter.smoothed_pose`),
        instead of at once at its filtered pose: the next scans are matched
        against a map that their own errors are not yet part of. 0: at once.
    """

    matcher: MatcherSettings = field(default_factory=MatcherSettings)
    sweep_s: float = 0.0
    sweep_direction: int = 1
    scan_period_s: float = 0.16
    map_source: str = "hits"
    fuse: bool = True
    odom_scale_std: float = 0.1
    odom_drift_std_deg_per_m: float = 10.0
    odom_turn_std: float = 0.02
    match_cov_scale: float = 1.0
    min_score_without_odometry: float = 0.3
    velocity_smoothing: float = 0.8
    min_travel_cm: float = 0.0
    min_turn_deg: float = 0.0
    hit_skipped: bool = True
    calibrate_odometry: bool = False
    calibration_length_cm: float = 300.0
    calibration_turn_cm: float = 30.0
    calibration_prior_cm: float = 100.0
    adaptive: AdaptiveSettings | None = None
    calibrate_turn: bool = True
    velocity_filter: VelocitySettings | None = None
    surface: bool = False
    surface_min_used: int = 8
    surface_patch_cells: int = 2
    surface_min_count: float = 6.0
    surface_max_ratio: float = 0.15
    surface_cov_scale: float = 1.0
    deadband_deg: float = 0.0
    deadband_cm: float = 0.0
    deadband_smoothing: float = 0.8
    no_odometry_weak_std_cm: float = 0.0
    no_odometry_weak_power: float = 4.0
    no_odometry_hit_lag: int = 0

    def validate(self) -> "TrackerSettings":
        self.matcher.validate()
        if not (math.isfinite(self.sweep_s) and self.sweep_s >= 0.0):
            raise ValueError(f"tracker sweep_s must be >= 0 s, got {self.sweep_s!r}")
        if self.sweep_direction not in (1, -1):
            raise ValueError(f"tracker sweep_direction must be 1 or -1, got {self.sweep_direction!r}")
        for name in ("odom_scale_std", "odom_drift_std_deg_per_m", "odom_turn_std", "match_cov_scale"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"tracker {name} must be > 0, got {v!r}")
        if not (math.isfinite(self.scan_period_s) and self.scan_period_s > 0.0):
            raise ValueError(f"tracker scan_period_s must be > 0 s, got {self.scan_period_s!r}")
        if not (0.0 <= self.velocity_smoothing < 1.0):
            raise ValueError(f"tracker velocity_smoothing must be in [0, 1), got {self.velocity_smoothing!r}")
        if not (0.0 <= self.min_score_without_odometry <= 1.0):
            raise ValueError("tracker min_score_without_odometry must be in [0, 1], "
                             f"got {self.min_score_without_odometry!r}")
        for name in ("calibration_length_cm", "calibration_turn_cm", "calibration_prior_cm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"tracker {name} must be > 0, got {v!r}")
        for name in ("deadband_deg", "deadband_cm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"tracker {name} must be >= 0, got {v!r}")
        if not (0.0 <= self.deadband_smoothing < 1.0):
            raise ValueError(f"tracker deadband_smoothing must be in [0, 1), got {self.deadband_smoothing!r}")
        for name in ("min_travel_cm", "min_turn_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"tracker {name} must be >= 0, got {v!r}")
        if self.adaptive is not None:
            self.adaptive.validate()
        if self.velocity_filter is not None:
            self.velocity_filter.validate()
        for name in ("surface_min_count", "surface_max_ratio", "surface_cov_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"tracker {name} must be > 0, got {v!r}")
        for name in ("surface_min_used", "surface_patch_cells"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= (3 if name == "surface_min_used" else 0)):
                raise ValueError(f"tracker {name} must be a whole number >= "
                                 f"{3 if name == 'surface_min_used' else 0}, got {v!r}")
        for name in ("no_odometry_weak_std_cm", "no_odometry_weak_power"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"tracker {name} must be >= 0, got {v!r}")
        lag = self.no_odometry_hit_lag
        if not (isinstance(lag, int) and not isinstance(lag, bool) and 0 <= lag <= 1000):
            raise ValueError(f"tracker no_odometry_hit_lag must be a whole number of scans in [0, 1000], got {lag!r}")
        if self.map_source not in MAP_SOURCES:
            raise ValueError(f"tracker map_source must be one of {MAP_SOURCES}, got {self.map_source!r}")
        return self


MAP_SOURCES = ("hits", "occupancy")


@dataclass
class TrackStep:
    """One scan's outcome.

    Attributes
    ----------
    pose : (3,) ndarray
        The corrected pose the scan was mapped at.
    prior : (3,) ndarray
        The prediction from odometry.
    odometry : (3,) ndarray or None
    match : MatchResult or None
        None for the first scan (nothing to match against) and for a scan
        the motion filter passed.
    skipped : bool
        The motion filter passed the scan: its pose is the odometry's
        increment chained onto the last corrected pose, unmatched.
    """

    pose: np.ndarray
    prior: np.ndarray
    odometry: np.ndarray | None
    match: MatchResult | None
    skipped: bool = False

    @property
    def fallback(self) -> str:
        """'' when the match was used in full (or the motion filter passed the scan), otherwise its verdict."""
        if self.skipped:
            return ""
        if self.match is None:
            return "first_scan"
        return "" if self.match.verdict == "ok" else self.match.verdict


class PoseTracker:
    """Predict, match, gate, map: one scan at a time.

    Parameters
    ----------
    mapper : Mapper
        Maps every scan at its corrected pose; its grid is the map matched against.
    settings : TrackerSettings, optional
    start_pose : (3,) array_like, optional
        Pose of the first scan; default its odometry.
    map_scans : bool
        Map every scan at its corrected pose (default). False: the caller
        maps it (the pipeline's pose stage); the tracker only keeps its hit map.

    Attributes
    ----------
    stats : dict
        ``scans``, ``matched`` (match used in full), ``skipped`` (passed by
        the motion filter), ``fallbacks`` (a Counter of verdicts),
        ``last_reason``, ``last_score``, ``last_covariance``.
    """

    def __init__(self, mapper, settings: TrackerSettings | None = None, start_pose=None, *,
                 map_scans: bool = True):
        self.mapper = mapper
        self.map_scans = bool(map_scans)
        self.settings = (settings or TrackerSettings()).validate()
        self._start = None if start_pose is None else np.asarray(start_pose, dtype=float).reshape(3)
        self._angles = np.asarray(mapper.spec.beam_angles_rad, dtype=float)
        self._frame_key = self._frame = None
        self.reset()

    def reset(self) -> None:
        g = self.mapper.settings
        self.hits = HitMap(g.cell_cm, g.origin_cm[0], g.origin_cm[1],
                           max_cells=int(g.max_size_cm / g.cell_cm) + 1)
        self.surfaces = SurfaceMap(g.cell_cm, g.origin_cm[0], g.origin_cm[1],
                                   max_cells=int(g.max_size_cm / g.cell_cm) + 1) if self.settings.surface else None
        self.last_pose = None
        self.covariance = np.zeros((3, 3))
        self.last_odometry = None
        self.last_t = None
        self._last_increment = np.zeros(3)
        self._innovation = np.zeros(3)
        # odometry and pose at the last matched scan: the motion filter's and the calibration's span
        self._matched_odometry = None
        self._matched_pose = None
        self._calib = OdometryCalibration(self.settings.calibration_length_cm,
                                          self.settings.calibration_turn_cm,
                                          self.settings.calibration_prior_cm,
                                          self.settings.calibrate_turn)
        a = self.settings.adaptive
        self.fusion = None if a is None else AdaptiveFusion(a)
        v = self.settings.velocity_filter
        self._cv = None if v is None else VelocityFilter(v, history=self.settings.no_odometry_hit_lag)
        # without odometry: (pose, end points) of the scans not yet in the hit map
        self._pending_hits: list = []
        self.stats = {"scans": 0, "matched": 0, "skipped": 0, "fallbacks": Counter(), "last_reason": "",
                      "last_score": math.nan, "last_covariance": None}

    def points(self, raw_cm, increment=None, dt_s=None) -> np.ndarray:
        """End points (robot frame at the stamp) of a scan's corrected returns, deskewed if set."""
        m = self.mapper
        corrected, kind = m.classify(raw_cm)
        s = self.settings
        if s.sweep_s > 0.0 and increment is not None:
            r = np.where(kind == kernels.BEAM_RETURN, corrected, np.nan)
            dt = s.scan_period_s if dt_s is None or not dt_s > 0 else dt_s
            rel = deskew.relative_beam_poses(increment, dt, len(r), min(s.sweep_s, dt), s.sweep_direction)
            return deskew.scan_points(r, self._angles, m.mount, m.spec.min_range_cm, m.settings.r_max_cm, rel)
        # no deskew: every beam leaves from the mount, in a direction that is the same every scan
        frame = self._beam_frame()
        if len(corrected) != len(frame[0]):  # the compiled pass does not check its bounds
            raise ValueError(f"a scan of {len(corrected)} beams for a sensor of {len(frame[0])}")
        out = np.empty((len(corrected), 2))
        k = beam_end_points(np.ascontiguousarray(corrected, dtype=np.float64), np.ascontiguousarray(kind),
                            kernels.BEAM_RETURN, frame[0], frame[1], frame[2], frame[3],
                            float(m.spec.min_range_cm), float(m.settings.r_max_cm), out)
        return out[:k]

    def _beam_frame(self):
        """(cos h, sin h, x0, y0) of the beams from the mount, as deskew.scan_points makes them; cached."""
        m = self.mapper
        key = (m.mount, self._angles.shape)
        if self._frame_key != key:
            # deskew.end_points' own arithmetic on an unmoved robot, so the points match it bit for bit
            S = deskew.sensor_poses(np.zeros((len(self._angles), 3)), m.mount)
            h = S[:, 2] + self._angles
            self._frame = (np.cos(h), np.sin(h), float(S[0, 0]), float(S[0, 1]))
            self._frame_key = key
        return self._frame

    def step(self, odometry, raw_cm, t_s: float | None = None) -> TrackStep:
        """Track and map one scan.

        Parameters
        ----------
        odometry : (3,) array_like or Pose or None
            Odometry pose at the scan's stamp; None: no odometry.
        raw_cm : (n_beams,) raw readings, NaN = no return.
        t_s : float, optional
            The scan's time stamp, for the deskew's motion per second.
        """
        odo = None
        if odometry is not None:
            odo = np.array([odometry.x_cm, odometry.y_cm, odometry.theta_rad]) if hasattr(odometry, "x_cm") \
                else np.asarray(odometry, dtype=float).reshape(3)
            if not np.all(np.isfinite(odo)):
                odo = None
        self.stats["scans"] += 1
        if self.last_pose is None:
            pose = self._start if self._start is not None else (odo if odo is not None else np.zeros(3))
            pose = np.asarray(pose, dtype=float).copy()
            if self.map_scans:
                self.mapper.step(tuple(pose), raw_cm, t_s)
            self._add_hits(pose, self.points(raw_cm))
            self.stats["fallbacks"]["first_scan"] += 1
            self._matched_odometry, self._matched_pose = odo, pose
            if self.fusion is not None:
                self.fusion.start(pose)
            self._remember(pose, odo, t_s, np.zeros(3))
            return TrackStep(pose, pose.copy(), odo, None)
        have_odo = odo is not None and self.last_odometry is not None
        raw_inc = None
        adaptive = self.fusion is not None and have_odo
        if have_odo:
            raw_inc = se2.between(self.last_odometry, odo)
            inc = self._calib.apply(raw_inc) if self.settings.calibrate_odometry and not adaptive else raw_inc
        else:
            inc = self._last_increment
        if adaptive:
            prior = self.fusion.predict(raw_inc)
            inc = se2.between(self.last_pose, prior)
        elif not have_odo and self._cv is not None:
            if self._cv.x is None:
                self._cv.start(self.last_pose)
            gap = (t_s - self.last_t) / self.settings.scan_period_s if (
                t_s is not None and self.last_t is not None) else 1.0
            prior = self._cv.predict(gap)
        else:
            prior = se2.compose(self.last_pose, inc)
        dt = None if (t_s is None or self.last_t is None) else t_s - self.last_t
        if have_odo and self._below_motion(odo):
            return self._skip(prior, odo, raw_cm, inc, dt, t_s)
        pts = self.points(raw_cm, inc, dt)
        grid = self.hits.grid if self.settings.map_source == "hits" else self.mapper.grid
        res = match_points(grid, pts, prior, self.settings.matcher)
        if not have_odo:
            # constant velocity is a guess: the match decides
            w = self.settings.matcher
            self.covariance = self.covariance + np.diag([(w.window_xy_cm / 2) ** 2, (w.window_xy_cm / 2) ** 2,
                                                         math.radians(w.window_theta_deg / 2) ** 2])
        elif not adaptive:
            self.covariance = self.covariance + self._process_noise(inc)
        if (not have_odo and res.verdict == "poor" and res.reason.startswith("score")
                and res.score >= self.settings.min_score_without_odometry):
            res = replace(res, pose=np.asarray(res.matched_pose, dtype=float).copy(), verdict="ok",
                          accepted=True, reason=f"score {res.score:.2f}: taken without odometry")
        refined = None
        if self.surfaces is not None and not adaptive and res.verdict not in ("too_few_points",):
            if have_odo or self._cv is None:
                refined = self._refine(prior, res, pts)
        if refined is not None:
            pose, res = refined
        elif not have_odo and self._cv is not None:
            pose = self._cv_update(res)
        elif adaptive:
            pose = self._fuse_adaptive(prior, res)
        elif self.settings.fuse:
            pose = self._fuse(prior, res)
        else:
            pose = np.asarray(res.pose, dtype=float).copy()
        pose[2] = float(se2.wrap(pose[2]))
        if res.verdict == "ok":
            self.stats["matched"] += 1
        else:
            self.stats["fallbacks"][res.verdict] += 1
        self.stats["last_reason"] = res.reason
        self.stats["last_score"] = res.score
        self.stats["last_covariance"] = res.covariance
        if self.map_scans:
            self.mapper.step(tuple(pose), raw_cm, t_s)
        if not have_odo and self._cv is not None and self.settings.no_odometry_hit_lag > 0:
            self._add_hits_smoothed(pose, pts)
        else:
            self._add_hits(pose, pts)
        if self.fusion is not None and not adaptive:
            self.fusion.set_pose(pose)
        if (raw_inc is not None and self.settings.calibrate_odometry and not adaptive
                and self._matched_odometry is not None
                and self._matched_pose is not None):
            # the whole span since the last match: the scans the filter passed in between are in it
            self._calib.add(se2.between(self._matched_odometry, odo), se2.between(self._matched_pose, pose))
        self._matched_odometry, self._matched_pose = odo, pose
        self._remember(pose, odo, t_s, se2.between(self.last_pose, pose))
        return TrackStep(pose, prior, odo, res)

    @property
    def calibration(self) -> "OdometryCalibration":
        """The odometry's errors learnt so far (exact unless ``calibrate_odometry``)."""
        return self._calib

    def _below_motion(self, odo) -> bool:
        """The motion filter: has the odometry moved too little since the last matched scan?"""
        s = self.settings
        if (s.min_travel_cm <= 0.0 and s.min_turn_deg <= 0.0) or self._matched_odometry is None:
            return False
        d = se2.between(self._matched_odometry, odo)
        return math.hypot(d[0], d[1]) < s.min_travel_cm and abs(math.degrees(d[2])) < s.min_turn_deg

    def _skip(self, prior, odo, raw_cm, inc, dt, t_s) -> TrackStep:
        """A scan the motion filter passes: the odometry's increment chained on, no match."""
        pose = np.asarray(prior, dtype=float).copy()
        pose[2] = float(se2.wrap(pose[2]))
        if self.fusion is None:
            self.covariance = self.covariance + self._process_noise(inc)
        self.stats["skipped"] += 1
        if self.map_scans:
            self.mapper.step(tuple(pose), raw_cm, t_s)
        if self.settings.hit_skipped:
            self._add_hits(pose, self.points(raw_cm, inc, dt))
        self._remember(pose, odo, t_s, inc)
        return TrackStep(pose, prior, odo, None, skipped=True)

    def _process_noise(self, inc) -> np.ndarray:
        """Covariance (world frame) the odometry adds over an increment."""
        s = self.settings
        ds = math.hypot(inc[0], inc[1])
        sd = s.odom_scale_std * ds
        sth = math.radians(s.odom_drift_std_deg_per_m) * ds / 100.0 + s.odom_turn_std * abs(inc[2])
        th = self.last_pose[2] if self.last_pose is not None else 0.0
        c, sn = math.cos(th), math.sin(th)
        R = np.array([[c, -sn], [sn, c]])
        Q = np.zeros((3, 3))
        Q[:2, :2] = R @ np.diag([sd * sd, (0.5 * sd) ** 2]) @ R.T
        Q[2, 2] = sth * sth
        return Q + np.diag([1e-4, 1e-4, 1e-8])

    def _sigma(self, pts) -> np.ndarray:
        return point_sigma_cm(self.mapper.spec, pts)

    def _add_hits(self, pose, pts) -> None:
        self.hits.add(pose, pts)
        if self.surfaces is not None:
            self.surfaces.add(pose, pts, self._sigma(pts))

    def _refine(self, prior, res: MatchResult, pts):
        """The point-to-line MAP pose and the result it stands for, or None (too few lines)."""
        s = self.settings
        start = res.matched_pose if res.verdict in ("ok", "ill_constrained") else prior
        pose, cov, used = refine_on_surfaces(self.surfaces, pts, self._sigma(pts) * math.sqrt(s.surface_cov_scale), start, prior, self.covariance,
                                             patch_cells=s.surface_patch_cells, min_count=s.surface_min_count,
                                             max_ratio=s.surface_max_ratio)
        if used < s.surface_min_used or not np.all(np.isfinite(pose)) or not np.all(np.isfinite(cov)):
            return None
        self.covariance = cov
        verdict = "ok"
        return np.asarray(pose, dtype=float), replace(res, pose=np.asarray(pose, dtype=float).copy(),
                                                      verdict=verdict, accepted=True,
                                                      reason="" if res.verdict == "ok" else
                                                      f"refined on {used} lines ({res.verdict} search)")

    def _match_noise(self, res: MatchResult) -> np.ndarray:
        """The match's covariance as the update takes it: scaled, its flat direction freed when ill-constrained."""
        Rm = np.array(res.covariance, dtype=float) * self.settings.match_cov_scale
        if res.verdict == "ill_constrained":
            # the search's neighbourhood bounds the flat direction's spread: free it
            ev, vec = np.linalg.eigh(Rm[:2, :2])
            ev[1] = max(ev[1], 1e6)
            Rm[:2, :2] = vec @ np.diag(ev) @ vec.T
            if res.reason.startswith("heading"):
                Rm[2, 2] = max(Rm[2, 2], 1e6)
        return Rm

    def _add_hits_smoothed(self, pose, pts) -> None:
        """Without odometry: the scan waits; the one ``no_odometry_hit_lag`` scans back goes in, smoothed."""
        pending = self._pending_hits
        pending.append((pose, pts))
        lag = len(pending) - 1
        if lag >= self.settings.no_odometry_hit_lag:
            _, old = pending.pop(0)
            self._add_hits(self._cv.smoothed_pose(lag), old)

    def _weak_direction_noise(self, Rm) -> np.ndarray:
        """The match's covariance with its weakest translation direction widened (``no_odometry_weak_*``)."""
        s0 = self.settings.no_odometry_weak_std_cm
        if s0 <= 0.0:
            return Rm
        # the translation block's largest eigenvalue and its direction, in closed form
        a, b, d = float(Rm[0, 0]), float(Rm[0, 1]), float(Rm[1, 1])
        lam = max(0.5 * (a + d) + math.hypot(0.5 * (a - d), b), 0.0)
        k = (math.sqrt(lam) / s0) ** self.settings.no_odometry_weak_power
        if k <= 1.0:
            return Rm
        ang = 0.5 * math.atan2(2.0 * b, a - d)
        c, s = math.cos(ang), math.sin(ang)
        w = (k - 1.0) * lam
        Rm = np.array(Rm, dtype=float)
        Rm[0, 0] += w * c * c
        Rm[0, 1] += w * c * s
        Rm[1, 0] += w * c * s
        Rm[1, 1] += w * s * s
        return Rm

    def _cv_update(self, res: MatchResult) -> np.ndarray:
        """Without odometry: the constant-velocity filter corrected by the match (not by a poor one)."""
        cv = self._cv
        if res.verdict in ("poor", "no_map", "too_few_points"):
            self.covariance = cv.pose_covariance
            return cv.x[:3].copy()
        Rm = self._match_noise(res)
        if res.verdict == "ok":  # an ill-constrained match's flat direction is free already
            Rm = self._weak_direction_noise(Rm)
        pose = cv.update(res.matched_pose, Rm)
        self.covariance = cv.pose_covariance
        return pose

    def _fuse(self, prior, res: MatchResult) -> np.ndarray:
        """Kalman update of the prediction by the match (none for a poor one)."""
        if res.verdict in ("poor", "no_map", "too_few_points"):
            return prior.copy()
        Rm = self._match_noise(res)
        P = self.covariance
        # 3 x 3 inverse by the adjugate: LAPACK's threads cost more than the sum
        K = P @ _inv3(P + Rm)
        d = np.asarray(res.matched_pose, dtype=float) - prior
        d[2] = float(se2.wrap(d[2]))
        self.covariance = (np.eye(3) - K) @ P
        s = self.settings
        if s.deadband_deg <= 0.0 and s.deadband_cm <= 0.0:
            return prior + K @ d
        # the corrections smoothed: one match's error alone does not leave the band
        a = s.deadband_smoothing
        e = self._innovation = a * self._innovation + (1.0 - a) * (K @ d)
        c = np.zeros(3)
        db = math.radians(s.deadband_deg)
        if abs(e[2]) > db:
            c[2] = math.copysign(abs(e[2]) - db, e[2])
        n = math.hypot(e[0], e[1])
        if n > s.deadband_cm:
            c[:2] = e[:2] * (n - s.deadband_cm) / n
        self._innovation = e - c
        return prior + c

    def _fuse_adaptive(self, prior, res: MatchResult) -> np.ndarray:
        """The adaptive filter's update by the match (none for a poor one)."""
        if res.verdict in ("poor", "no_map", "too_few_points"):
            return prior.copy()
        ill = res.verdict == "ill_constrained"
        pose = self.fusion.update(res.matched_pose, res.covariance, flat_free=ill,
                                  heading_free=ill and res.reason.startswith("heading"))
        self.covariance = self.fusion.P[:3, :3].copy()
        return pose

    def _remember(self, pose, odo, t_s, increment):
        self.last_pose = pose
        if odo is not None:
            self.last_odometry = odo
        self.last_t = t_s
        # without odometry the prediction is the motion so far: averaged over
        # a few scans, or one match's error along a corridor is repeated each scan
        a = self.settings.velocity_smoothing
        self._last_increment = a * np.asarray(self._last_increment) + (1.0 - a) * np.asarray(increment)


class OdometryCalibration:
    """The odometry's systematic errors, fitted to corrected increments.

    The model: a true increment is the odometry's with its translation times
    ``scale`` and its heading change plus ``turn`` times itself and ``drift``
    (rad/cm) times the distance. Fitted with exponential forgetting over
    ``length_cm`` of travel (a radian turned counting as ``turn_cm``),
    around a prior of exact odometry worth ``prior_cm`` of travel (and a
    radian of turning). The distance scale is a ratio of sums, so a whole
    window's corrected increments telescope: it compares the corrected path
    with the odometry's, not one match with one increment.
    """

    def __init__(self, length_cm: float = 300.0, turn_cm: float = 30.0, prior_cm: float = 100.0,
                 fit_turn: bool = True):
        self.fit_turn = bool(fit_turn)
        self.length_cm = float(length_cm)
        self.turn_cm = float(turn_cm)
        self.prior_cm = float(prior_cm)
        self._ds_sum = 0.0  # odometry's distance over the window
        self._along_sum = 0.0  # corrected distance along it
        self._A = np.zeros((2, 2))  # heading residual on (turned rad, driven cm)
        self._b = np.zeros(2)
        self._step = np.array([0.02, 1.0])  # typical |turn| and distance of an increment, for the prior's weight
        self.scale, self.turn, self.drift = 1.0, 0.0, 0.0

    def apply(self, inc) -> np.ndarray:
        """The odometry increment with the fitted errors taken out."""
        inc = np.asarray(inc, dtype=float)
        ds = math.hypot(inc[0], inc[1])
        return np.array([inc[0] * self.scale, inc[1] * self.scale,
                         inc[2] * (1.0 + self.turn) + self.drift * ds])

    def add(self, odo_inc, true_inc) -> None:
        """One raw odometry increment and the corrected increment over the same scans."""
        o = np.asarray(odo_inc, dtype=float)
        t = np.asarray(true_inc, dtype=float)
        ds = math.hypot(o[0], o[1])
        f = math.exp(-(ds + self.turn_cm * abs(o[2])) / self.length_cm)
        self._ds_sum *= f
        self._along_sum *= f
        self._A *= f
        self._b *= f
        if ds > 0.0:
            self._ds_sum += ds
            self._along_sum += (t[0] * o[0] + t[1] * o[1]) / ds
            self._step[1] = 0.98 * self._step[1] + 0.02 * ds
        if abs(o[2]) > 1e-3:
            self._step[0] = 0.98 * self._step[0] + 0.02 * abs(o[2])
        u = np.array([o[2], ds])
        self._A += np.outer(u, u)
        self._b += u * float(se2.wrap(t[2] - o[2]))
        P = self.prior_cm
        self.scale = (self._along_sum + P) / (self._ds_sum + P)
        # the prior: exact odometry over a radian turned and prior_cm driven, in steps of the usual size
        A = self._A + np.diag([1.0 * self._step[0], P * self._step[1]])
        if self.fit_turn:
            sol = _solve2(A, self._b)
            self.turn, self.drift = float(sol[0]), float(sol[1])
        else:
            self.turn, self.drift = 0.0, float(self._b[1] / A[1, 1])


def _solve2(A, b) -> np.ndarray:
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return np.array([A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]]) / det


def _inv3(M) -> np.ndarray:
    a, b, c = M[0]
    d, e, f = M[1]
    g, h, i = M[2]
    A = np.array([[e * i - f * h, c * h - b * i, b * f - c * e],
                  [f * g - d * i, a * i - c * g, c * d - a * f],
                  [d * h - e * g, b * g - a * h, a * e - b * d]])
    return A / (a * A[0, 0] + b * A[1, 0] + c * A[2, 0])


def track_run(odometry, ranges_cm, mapper, settings: TrackerSettings | None = None,
              start_pose=None, times_s=None):
    """Run a whole log through a mapper and a tracker.

    Parameters
    ----------
    odometry : (N, 3) array_like (rows may be NaN: no odometry for that scan)
    ranges_cm : (N, n_beams) raw readings, NaN = no return
    mapper : Mapper
        Holds the map made from the corrected poses (its ``spec`` is the scanner's).
    times_s : (N,) array_like, optional

    Returns
    -------
    poses : (N, 3) ndarray
        Corrected poses.
    steps : list of TrackStep
    tracker : PoseTracker
    """
    tr = PoseTracker(mapper, settings, start_pose)
    odo = np.asarray(odometry, dtype=float).reshape(-1, 3)
    R = np.asarray(ranges_cm, dtype=float)
    if len(R) != len(odo):
        raise ValueError(f"track_run: {len(odo)} odometry poses for {len(R)} scans")
    steps = []
    for k in range(len(odo)):
        steps.append(tr.step(odo[k], R[k], None if times_s is None else float(times_s[k])))
    return np.array([s.pose for s in steps]).reshape(-1, 3), steps, tr
