"""Loop closure: revisits found by scan-to-submap matching, closed in a pose graph.

A revisit is a scan whose estimated pose lies near an older one
(``max_distance_cm``) although the path between them is long
(``min_travel_cm``): drift may have moved the estimate, so the scan is
matched, with a wide window, against a submap made of the older scan and
its neighbours (their end points at their estimated poses, a
:class:`~irmap_gui.core.pose.matcher.HitMap`). A match the gate calls
``ok`` (good score, well constrained both ways) becomes a loop edge: the
scan's pose seen from the older one, with the match's covariance.

The chain between consecutive scans comes, where the run has odometry,
from the odometry itself with its systematic errors taken out (a distance
scale, a turn scale and a heading drift per distance: fitted over the whole
run, :func:`fit_odometry_errors_whole_run`, the dead-reckoned odometry laid
on every tracked pose and on the closures, and taken out only when
evidenced; or over stretches that begin and end on straight driving,
:func:`fit_odometry_errors`; ``LoopClosureSettings.calibration``), and the
tracked poses add an edge every
``track_edge_scans``: over a few metres the odometry's shape is the better
one (the tracked heading jitters by about 0.3 deg a scan and lags in turns),
over the whole run the tracker's. Without odometry the chain is the tracked
increments. gtsam optimises the graph
(:class:`~irmap_gui.core.pose.posegraph.PoseGraph`); the caller re-maps the
log with the optimised poses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from irmap_gui.core.pose import se2
from irmap_gui.core.pose.matcher import HitMap, MatcherSettings, match_points
from irmap_gui.core.pose.posegraph import Edge, PoseGraph, odometry_covariance


#: The ways :func:`build_graph` fits the odometry's errors (``LoopClosureSettings.calibration``).
CALIBRATIONS = ("auto", "whole_run", "windows")


def _loop_matcher() -> MatcherSettings:
    return MatcherSettings(window_xy_cm=60.0, window_theta_deg=15.0, coarse_cells=6, min_score=0.6,
                           max_std_cm=5.0, max_std_deg=1.5, prior_weight=0.0)


@dataclass(frozen=True)
class LoopClosureSettings:
    """Attributes
    ----------
    min_travel_cm : float
        Path length between two scans for a closure between them.
    max_distance_cm : float
        Largest distance between their estimated positions.
    submap_radius_cm : float
        The submap holds the older scans (by ``min_travel_cm``) taken within
        this distance of the scan's estimate: what it sees may have been
        seen from anywhere near, facing any way.
    submap_scans : int
        At most this many of them (the nearest).
    keyframe_every : int
        Every n-th scan is tried against the older ones.
    min_gap_scans : int
        Closures are kept at least this many scans apart (one revisit gives
        one or a few edges, not dozens of correlated ones).
    matcher : MatcherSettings
        The submap match: a wide window, no pull towards the prior, a strict gate.
    cov_scale : float
        The match's covariance is multiplied by this in the graph.
    calibrate_odometry : bool
        Chain the odometry's increments with its fitted errors taken out
        (where the run has odometry); False: the increments of the poses.
    calibration_window_cm : float
        Travel between the ends of the stretches the errors are fitted on.
    track_edge_scans : int
        With the odometry chain, an edge from the tracked poses every this
        many scans (0: none).
    track_edge_std_cm, track_edge_std_deg : float
        Its standard deviations (the tracked poses' error over 25 scans on
        ``benchmarks/bench_pose.py``'s runs: about 2.3 cm and 1.8 deg).
    calibration : str
        How the odometry's errors are fitted: ``whole_run``
        (:func:`fit_odometry_errors_whole_run`: the dead-reckoned odometry
        against every tracked pose and the closures), ``windows``
        (:func:`fit_odometry_errors`: stretch by stretch), or ``auto``:
        without closures ``whole_run`` (the stretches take the tracker's
        heading errors for the odometry's: lecture room at 2 %, F1 0.54
        against 0.98), with closures the one whose dead-reckoned odometry
        meets them best (:func:`loop_residual`): on ``loop_ring``, where
        the tracker drifts, the stretches (APE 2.8 cm against 8.6); in the
        lecture room with true closures the whole run (F1 0.987 against
        0.933 at 2 %, 1 deg/m).
    calibration_std_cm, calibration_std_deg : float
        ``whole_run``: the weights of the tracked poses' position and heading
        residuals (about the tracker's own error).
    calibration_min_t : float
        ``whole_run``: the fitted errors are taken out only when one of them
        is at least this many standard errors from zero (the tracked
        poses' residuals counted independent once every
        ``track_edge_scans``); otherwise the odometry is taken as exact
        (what the tracker sees of it is its own error).
    """

    min_travel_cm: float = 500.0
    max_distance_cm: float = 100.0
    submap_radius_cm: float = 150.0
    submap_scans: int = 60
    keyframe_every: int = 5
    min_gap_scans: int = 10
    matcher: MatcherSettings = field(default_factory=_loop_matcher)
    cov_scale: float = 4.0
    calibrate_odometry: bool = True
    calibration_window_cm: float = 50.0
    track_edge_scans: int = 25
    track_edge_std_cm: float = 2.5
    track_edge_std_deg: float = 2.0
    calibration: str = "auto"
    calibration_std_cm: float = 5.0
    calibration_std_deg: float = 1.0
    calibration_min_t: float = 5.0

    def validate(self) -> "LoopClosureSettings":
        if self.calibration not in CALIBRATIONS:
            raise ValueError(f"loop closure calibration must be one of {', '.join(CALIBRATIONS)}, "
                             f"got {self.calibration!r}")
        for name in ("min_travel_cm", "max_distance_cm", "cov_scale", "submap_radius_cm",
                     "calibration_window_cm", "track_edge_std_cm", "track_edge_std_deg",
                     "calibration_std_cm", "calibration_std_deg", "calibration_min_t"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"loop closure {name} must be > 0, got {v!r}")
        for name in ("submap_scans", "keyframe_every", "min_gap_scans", "track_edge_scans"):
            v = getattr(self, name)
            if int(v) != v or v < (1 if name == "keyframe_every" else 0):
                raise ValueError(f"loop closure {name} must be a whole number >= "
                                 f"{1 if name == 'keyframe_every' else 0}, got {v!r}")
        self.matcher.validate()
        return self


def path_length_cm(poses) -> np.ndarray:
    """(N,) distance travelled up to each pose (cm)."""
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    step = np.hypot(np.diff(P[:, 0]), np.diff(P[:, 1]))
    return np.concatenate([[0.0], np.cumsum(step)])


def submap(poses, points, indices, cell_cm: float = 5.0) -> HitMap:
    """The end points of the scans ``indices`` at their poses."""
    idx = [int(k) for k in indices]
    p0 = np.asarray(poses[idx[0]], dtype=float)
    hm = HitMap(cell_cm, float(p0[0]), float(p0[1]))
    for k in idx:
        hm.add(poses[k], points[k])
    return hm


def find_loop_closures(poses, points, settings: LoopClosureSettings | None = None,
                       cell_cm: float = 5.0) -> list[Edge]:
    """Loop edges for a trajectory.

    Parameters
    ----------
    poses : (N, 3) array_like
        Estimated poses (odometry or tracked).
    points : sequence of (m_k, 2) arrays
        Each scan's end points in its robot frame (as the tracker makes them).
    """
    s = (settings or LoopClosureSettings()).validate()
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    if len(points) != len(P):
        raise ValueError(f"loop closure: {len(P)} poses for {len(points)} scans")
    travel = path_length_cm(P)
    edges: list[Edge] = []
    last = -10 ** 9
    for i in range(0, len(P), int(s.keyframe_every)):
        if i - last < s.min_gap_scans or len(points[i]) < s.matcher.min_points:
            continue
        older = np.nonzero(travel[i] - travel > s.min_travel_cm)[0]
        if len(older) == 0:
            continue
        d = np.hypot(P[older, 0] - P[i, 0], P[older, 1] - P[i, 1])
        near = d < s.max_distance_cm
        if not np.any(near):
            continue
        j = int(older[near][np.argmin(d[near])])
        inside = d < s.submap_radius_cm
        members = older[inside][np.argsort(d[inside])][: int(s.submap_scans)]
        hm = submap(P, points, np.sort(members), cell_cm)
        res = match_points(hm.grid, points[i], P[i], s.matcher)
        if res.verdict != "ok":
            continue
        edges.append(Edge(j, i, se2.between(P[j], res.matched_pose), res.covariance * s.cov_scale,
                          "loop", res.score))
        last = i
    return edges


@dataclass(frozen=True)
class OdometryErrors:
    """The odometry's systematic errors, as :func:`fit_odometry_errors` found them.

    A corrected increment is ``(dx * scale, dy * scale, dtheta * (1 + turn)
    + drift_rad_per_cm * distance)``; ``windows`` stretches (poses, for the
    whole-run fit) were fitted (0: none could be, the errors are the
    identity's); ``t`` (whole-run fit only) the largest error over its
    standard error.
    """

    scale: float = 1.0
    turn: float = 0.0
    drift_rad_per_cm: float = 0.0
    windows: int = 0
    t: float = math.nan

    def as_dict(self) -> dict:
        d = {"scale": round(float(self.scale), 5), "turn": round(float(self.turn), 5),
             "drift_deg_per_m": round(math.degrees(self.drift_rad_per_cm) * 100.0, 4),
             "windows": self.windows}
        if math.isfinite(self.t):
            d["t"] = round(float(self.t), 2)
        return d

    def dead_reckon(self, odometry, start) -> np.ndarray:
        """(N, 3) poses: the corrected increments chained from ``start``."""
        inc = self.increments(odometry)
        p0 = np.asarray(start, dtype=float).reshape(3)
        th = p0[2] + np.concatenate([[0.0], np.cumsum(inc[:, 2])])
        c, s = np.cos(th[:-1]), np.sin(th[:-1])
        x = p0[0] + np.concatenate([[0.0], np.cumsum(c * inc[:, 0] - s * inc[:, 1])])
        y = p0[1] + np.concatenate([[0.0], np.cumsum(s * inc[:, 0] + c * inc[:, 1])])
        return np.column_stack([x, y, th])

    def increments(self, odometry) -> np.ndarray:
        """(N - 1, 3) corrected increments between consecutive odometry poses."""
        O = np.asarray(odometry, dtype=float).reshape(-1, 3)
        d = se2.between(O[:-1], O[1:]).reshape(-1, 3)
        ds = np.hypot(d[:, 0], d[:, 1])
        return np.column_stack([d[:, 0] * self.scale, d[:, 1] * self.scale,
                                d[:, 2] * (1.0 + self.turn) + self.drift_rad_per_cm * ds])


#: Half-width (scans) and largest heading change over it (deg) for an odometry
#: pose to count as on straight driving: the tracker lags in turns, so the
#: fit's stretches end only where both headings have settled.
STRAIGHT_SCANS = 5
STRAIGHT_DEG = 0.5
#: The fit's pull towards no turn scale and no drift (standard deviations):
#: where the run gives no evidence for one (no turns) it stays near zero.
TURN_PRIOR = 0.1
DRIFT_PRIOR_RAD_PER_CM = math.radians(5.0) / 100.0
#: Fits beyond these are taken for a failed tracking, not an odometry's errors.
MAX_SCALE_ERROR = 0.3
MAX_TURN_ERROR = 0.3
MAX_DRIFT_RAD_PER_CM = math.radians(20.0) / 100.0
#: The tracked heading's own noise over a stretch, against which those priors weigh.
HEADING_NOISE_RAD = math.radians(1.0)


def fit_odometry_errors(odometry, poses, window_cm: float = 50.0) -> OdometryErrors:
    """Fit the odometry's distance scale, turn scale and heading drift against ``poses``.

    The stretches run between odometry poses on straight driving (heading
    steady over ``STRAIGHT_SCANS`` either side), each at least ``window_cm``
    of travel after the last. ``scale`` is the ratio of the poses' summed
    straight-line lengths to the odometry's; ``turn`` and ``drift`` solve
    ``dtheta_poses - dtheta_odo = turn * dtheta_odo + drift * distance`` by
    least squares over the stretches (a weak prior towards zero). The
    simulator's scale error stretches both wheels, so it scales turns too:
    the turn term is what a single distance scale misses.

    Parameters
    ----------
    odometry, poses : (N, 3) array_like
        Odometry (NaN rows where a scan had none) and the tracked poses.
    """
    O = np.asarray(odometry, dtype=float).reshape(-1, 3)
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    if len(O) != len(P):
        raise ValueError(f"odometry fit: {len(O)} odometry poses for {len(P)} poses")
    m = STRAIGHT_SCANS
    ok = np.all(np.isfinite(O), axis=1) & np.all(np.isfinite(P), axis=1)
    if len(O) < 2 * m + 2 or not np.all(ok):
        return OdometryErrors()
    th_o = np.unwrap(O[:, 2])
    th_p = np.unwrap(P[:, 2])
    steady = np.zeros(len(O), dtype=bool)
    steady[m:-m] = np.abs(th_o[2 * m:] - th_o[:-2 * m]) < math.radians(STRAIGHT_DEG)
    travel = path_length_cm(O)
    ends: list[int] = []
    for k in np.nonzero(steady)[0]:
        if not ends or travel[k] - travel[ends[-1]] >= window_cm:
            ends.append(int(k))
    if len(ends) < 3:
        return OdometryErrors()
    i, j = np.array(ends[:-1]), np.array(ends[1:])
    ds = travel[j] - travel[i]
    chord_o = np.hypot(O[j, 0] - O[i, 0], O[j, 1] - O[i, 1])
    chord_p = np.hypot(P[j, 0] - P[i, 0], P[j, 1] - P[i, 1])
    scale = float(chord_p.sum() / chord_o.sum()) if chord_o.sum() > 0 else 1.0
    dth_o = th_o[j] - th_o[i]
    A = np.vstack([np.column_stack([dth_o, ds]),
                   [[HEADING_NOISE_RAD / TURN_PRIOR, 0.0], [0.0, HEADING_NOISE_RAD / DRIFT_PRIOR_RAD_PER_CM]]])
    y = np.concatenate([(th_p[j] - th_p[i]) - dth_o, [0.0, 0.0]])
    turn, drift = np.linalg.lstsq(A, y, rcond=None)[0]
    if not (abs(scale - 1.0) <= MAX_SCALE_ERROR and abs(turn) <= MAX_TURN_ERROR
            and abs(drift) <= MAX_DRIFT_RAD_PER_CM):
        return OdometryErrors()  # a tracker gone astray, not an odometry: nothing to trust
    return OdometryErrors(scale, float(turn), float(drift), len(i))


def fit_odometry_errors_whole_run(odometry, poses, closures=(), *, std_cm: float = 5.0,
                                  std_deg: float = 1.0, min_t: float = 5.0,
                                  correlation_scans: int = 25) -> OdometryErrors:
    """Fit the odometry's distance scale, turn scale and heading drift over the whole run.

    The odometry, corrected and dead-reckoned from the first pose, is laid
    on every pose of ``poses`` (position residuals over ``std_cm``, heading
    over ``std_deg``) and on the closures (their covariance), and the three
    errors solve that by robust least squares (Huber; weak priors towards
    zero as in :func:`fit_odometry_errors`). Over the whole run the
    tracker's errors, a few centimetres and degrees that come and go,
    average out, where a stretch of 50 cm takes them for the odometry's: on
    the lecture room at 2 %, 1 deg/m the stretches gave a scale of 0.969
    (true 0.982) and the dead-reckoned run F1 0.53; the whole run 0.978
    and 0.976 (docs/pose.md, *Loop closure and the pose graph*).

    Returns
    -------
    OdometryErrors
        ``windows`` is the number of poses fitted and ``t`` the largest of
        the three errors over its standard error (the residuals counted as
        independent once every ``correlation_scans``). Below ``min_t`` no
        error is evidenced (on exact odometry the fit is the tracker's own
        error: t 3.3 at most; 0.5 %, 0.25 deg/m: 10), and the identity comes
        back with ``windows`` set (the chain is the odometry as it is).
        ``windows`` 0: no fit (scans without odometry, too few, or errors
        beyond ``MAX_*``: a tracker gone astray).
    """
    O = np.asarray(odometry, dtype=float).reshape(-1, 3)
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    if len(O) != len(P):
        raise ValueError(f"odometry fit: {len(O)} odometry poses for {len(P)} poses")
    if len(O) < 2 * STRAIGHT_SCANS + 2 or not (np.all(np.isfinite(O)) and np.all(np.isfinite(P))):
        return OdometryErrors()
    from scipy.optimize import least_squares

    loops = [(int(e.i), int(e.j), np.asarray(e.measurement, dtype=float),
              np.linalg.cholesky(np.linalg.inv(np.asarray(e.covariance, dtype=float))).T) for e in closures]
    sth = math.radians(std_deg)
    drift_unit = 1e-4  # rad per cm: the solver's variables all of order one

    def errors_of(v) -> OdometryErrors:
        return OdometryErrors(1.0 + float(v[0]), float(v[1]), float(v[2]) * drift_unit, len(P))

    def residuals(v) -> np.ndarray:
        Q = errors_of(v).dead_reckon(O, P[0])
        r = [(Q[:, 0] - P[:, 0]) / std_cm, (Q[:, 1] - P[:, 1]) / std_cm, se2.wrap(Q[:, 2] - P[:, 2]) / sth]
        for i, j, m, W in loops:
            d = se2.between(Q[i], Q[j]) - m
            d[2] = se2.wrap(d[2])
            r.append(W @ d)
        r.append([v[1] * HEADING_NOISE_RAD / TURN_PRIOR / sth,
                  v[2] * drift_unit * HEADING_NOISE_RAD / DRIFT_PRIOR_RAD_PER_CM / sth])
        return np.concatenate([np.ravel(x) for x in r])

    sol = least_squares(residuals, np.zeros(3), loss="huber", f_scale=2.0)
    fit = errors_of(sol.x)
    if not (abs(fit.scale - 1.0) <= MAX_SCALE_ERROR and abs(fit.turn) <= MAX_TURN_ERROR
            and abs(fit.drift_rad_per_cm) <= MAX_DRIFT_RAD_PER_CM):
        return OdometryErrors()
    # each error's standard error, the residuals taken as independent only one in
    # ``correlation_scans`` (the tracker's errors last that long)
    r = residuals(sol.x)
    JtJ = sol.jac.T @ sol.jac
    try:
        se = np.sqrt(np.diag(np.linalg.inv(JtJ)) * float(np.mean(r ** 2)) * max(int(correlation_scans), 1))
    except np.linalg.LinAlgError:
        se = np.full(3, np.inf)
    t = float(np.max(np.abs(sol.x) / np.maximum(se, 1e-12)))
    if not t >= min_t:
        return OdometryErrors(windows=len(P), t=t)
    return replace(fit, t=t)


def build_graph(poses, closures, settings: LoopClosureSettings | None = None, *, odometry=None,
                **odometry_model):
    """The pose graph of a run: its chain, the tracked edges and the closures.

    Parameters
    ----------
    poses : (N, 3) tracked poses (the initial values).
    closures : list of Edge (:func:`find_loop_closures`).
    odometry : (N, 3), optional
        The run's odometry. Given for every scan, and
        ``settings.calibrate_odometry``, the chain is its corrected increments
        (:func:`fit_odometry_errors`) and the tracked poses add an edge every
        ``track_edge_scans``; with ``calibrate_odometry`` off the chain is
        its increments as they are; otherwise (no odometry, NaN rows where
        scans had none, or no fit: ``errors.windows`` 0) the increments of
        ``poses``.
    odometry_model : keywords of :func:`~irmap_gui.core.pose.posegraph.odometry_covariance`.

    Returns
    -------
    graph : PoseGraph
    errors : OdometryErrors or None
        The odometry's fitted errors (None: not tried; ``windows`` 0: no fit,
        the chain is the poses').
    """
    s = (settings or LoopClosureSettings()).validate()
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    g = PoseGraph(P)
    errors = None
    O = None if odometry is None else np.asarray(odometry, dtype=float).reshape(-1, 3)
    if O is not None and len(O) != len(P):
        raise ValueError(f"pose graph: {len(O)} odometry poses for {len(P)} poses")
    if O is not None and not np.all(np.isfinite(O)):
        O = None  # scans without odometry: the fit and the chain would have holes
    if O is not None and s.calibrate_odometry and s.calibration == "auto":
        if not closures:
            return build_graph(P, closures, replace(s, calibration="whole_run"), odometry=O, **odometry_model)
        # the closures are the evidence the tracked poses are not: the fit whose dead-reckoned
        # odometry meets them best (after the optimisation both meet them nearly alike)
        tries = [build_graph(P, closures, replace(s, calibration=c), odometry=O, **odometry_model)
                 for c in ("windows", "whole_run")]
        return min(tries, key=lambda t: loop_residual(closures, t[1].dead_reckon(O, P[0]))
                   if t[1] is not None and t[1].windows > 0 else math.inf)
    if O is None or not s.calibrate_odometry:
        g.add_odometry_chain(O, **odometry_model)
    elif (errors := _fit(O, P, closures, s)).windows == 0:
        g.add_odometry_chain(None, **odometry_model)  # nothing fitted: the raw odometry would drift
    else:
        for k, d in enumerate(errors.increments(O)):
            g.add_edge(k, k + 1, d, odometry_covariance(d, **odometry_model), "odometry")
        L = int(s.track_edge_scans)
        if L > 0:
            cov = np.diag([s.track_edge_std_cm ** 2, s.track_edge_std_cm ** 2,
                           math.radians(s.track_edge_std_deg) ** 2])
            for k in range(0, len(P) - L, L):
                g.add_edge(k, k + L, se2.between(P[k], P[k + L]), cov, "odometry")
    for e in closures:
        g.add_edge(e.i, e.j, e.measurement, e.covariance, "loop", e.score)
    return g, errors


def loop_residual(closures, poses) -> float:
    """Mean squared Mahalanobis residual of the closures at ``poses`` (0 without closures)."""
    Q = np.asarray(poses, dtype=float).reshape(-1, 3)
    total = 0.0
    for e in closures:
        d = se2.between(Q[e.i], Q[e.j]) - e.measurement
        d[2] = se2.wrap(d[2])
        total += float(d @ np.linalg.solve(e.covariance, d))
    return total / max(len(closures), 1)


def _fit(O, P, closures, s: LoopClosureSettings) -> OdometryErrors:
    if s.calibration == "windows":
        return fit_odometry_errors(O, P, s.calibration_window_cm)
    return fit_odometry_errors_whole_run(O, P, closures, std_cm=s.calibration_std_cm,
                                         std_deg=s.calibration_std_deg, min_t=s.calibration_min_t,
                                         correlation_scans=s.track_edge_scans or 25)


def close_loops(poses, points, settings: LoopClosureSettings | None = None, *, odometry=None,
                cell_cm: float = 5.0, **odometry_model):
    """Find loop closures and optimise the trajectory with them.

    Parameters
    ----------
    poses : (N, 3) estimated poses (the graph's initial values).
    points : the scans' end points, robot frame.
    odometry : (N, 3), optional
        The run's odometry: the chain's source (see :func:`build_graph`);
        default the increments of ``poses``.
    odometry_model : keywords of :func:`~irmap_gui.core.pose.posegraph.odometry_covariance`.

    Returns
    -------
    optimised : (N, 3) ndarray
        ``poses`` unchanged when no closure was found and the chain is not
        the calibrated odometry's (:func:`calibrated`).
    closures : list of Edge
    """
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    closures = find_loop_closures(P, points, settings, cell_cm)
    if not closures and odometry is None:
        return P.copy(), closures
    g, errors = build_graph(P, closures, settings, odometry=odometry, **odometry_model)
    if not closures and not calibrated(errors):
        return P.copy(), closures
    return g.optimize(), closures


def calibrated(errors: OdometryErrors | None) -> bool:
    """The graph's chain is the odometry's (its errors fitted out, or none evidenced).

    Such a graph improves on the tracked poses even without a closure: the
    odometry's shape between scans, anchored by the tracked edges.
    """
    return errors is not None and errors.windows > 0
