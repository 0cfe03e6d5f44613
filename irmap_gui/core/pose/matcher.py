"""Scan-to-map matching: a correlative search with a gradient refinement.

The method is Olson's real-time correlative scan matching (as Karto and
slam_toolbox use it) on our own grid, followed by a Gauss-Newton step on the
same smooth field (as Hector mapping refines):

1. **Likelihood field.** Around the scan, every occupied cell of the map
   (log-odds above ``occupied_logodds``) adds ``w exp(-d² / 2σ²)`` to the
   cells within 2σ (the cell-centre distance d, σ = ``sigma_cm``; w is the
   cell's log-odds over the largest within two cells, scaled so that a
   wall one cell thick reads 1 on its line): a blurred map, smooth to
   sub-cell level, whose ridge lies where a band of occupied cells across a
   wall is densest (the middle of a wall on a cell boundary) instead of
   being flat across it. Built per match over the box the search
   can reach, so a map that changes every scan costs nothing extra.
2. **Coarse-to-fine search** over heading offsets (``±window_theta_deg`` in
   steps at which the farthest return moves about one cell) and translations
   (``±window_xy_cm`` in whole cells, so a translation is an index shift).
   A coarse table holds, per cell, the field's maximum over the
   ``coarse_cells`` x ``coarse_cells`` block of translations starting there:
   the score of a block on it bounds every translation inside, so blocks are
   opened best first and the search stops when no block left can beat the
   best pose found (branch and bound: the same answer as the full search).
   A penalty for leaving the prior (``prior_weight``, as Karto's distance
   and angle penalties) decides ties along a wall for the prior.
3. **Covariance** from the score distribution around the best pose (Olson's
   estimate: the scores, taken as log-likelihoods, weigh the neighbouring
   poses), plus the search's own resolution.
4. **Refinement**: Gauss-Newton on the bilinear field (the prior's penalty
   as residuals of its own), sub-cell and sub-step, each step kept only when
   it lowers the objective (halved up to three times first).
5. **Gate**: the match is used unless it is poor (mean field value of the
   returns below ``min_score``, the optimum lying beyond the window, too few
   returns, no map there) or ill-constrained (the covariance's largest
   translation standard deviation above ``max_std_cm``, or the heading's
   above ``max_std_deg``: a view of one wall fixes only the direction across
   it). A poor match falls back to the prior; an ill-constrained one keeps
   the prior along its flat direction and takes the match across it.

The kernel is generic in the beam layout: it takes end points in the robot
frame (from :func:`irmap_gui.core.pose.deskew.scan_points`), whatever
scanner made them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from irmap_gui.core.grid import OccupancyGrid
from irmap_gui.core.pose import se2
from irmap_gui.core.pose.correlative import (_N_OUT, _O_BLOCKS, _O_COV, _O_EDGE, _O_EVALS, _O_GN, _O_OCC,
                                              _O_RAW, _O_SCORE, _O_T, _O_X, add_at_shifted, finite_points,
                                              hit_cells, match_kernel)

VERDICTS = ("ok", "ill_constrained", "poor", "too_few_points", "no_map")



@dataclass(frozen=True)
class MatcherSettings:
    """The matcher's parameters (defaults for the PB9-01 on 5 cm cells).

    Attributes
    ----------
    window_xy_cm : float
        Half-width of the translation search around the prior (cm).
    window_theta_deg : float
        Half-width of the heading search (degrees); turns on the spot move
        about 10 deg between PB9-01 scans.
    theta_step_deg : float or None
        Heading step; None: the angle at which the farthest return moves one
        cell (about 0.9 deg at 3 m and 5 cm).
    sigma_cm : float
        Blur of the likelihood field (cm): the sensor's error and the cell's
        quantisation together.
    occupied_logodds : float
        Cells above this log-odds are surfaces.
    coarse_cells : int
        Side of the coarse search's translation blocks (cells). The answer is
        the full search's whatever the size; 3 tiles the default ±4-cell
        window (9 cells) exactly, and opens about half the poses 4 did.
    refine_iterations : int
        Gauss-Newton steps after the search (0: none).
    cov_cells, cov_steps : int
        Neighbourhood of the best pose over which the covariance is taken:
        ± cells in x and y, ± heading steps.
    cov_temperature : float
        Scores are divided by this before being taken as log-likelihoods;
        > 1 widens the covariance (beams are not independent).
    prior_weight : float
        Penalty per return for a pose at the edge of the window (in x, y or
        heading; quadratic inside it), as Karto's distance and angle
        penalties: where the scan cannot tell poses apart (along a wall) the
        prior wins, instead of the noise.
    min_score : float
        Smallest mean field value of the returns for a match to be used.
    min_points : int
        Fewest returns to match at all.
    min_occupied : int
        Fewest occupied map cells within reach to match at all.
    max_std_cm, max_std_deg : float
        Largest standard deviation along any translation direction, and of
        the heading, for a match to count as well constrained.
    field_cap : float or None
        Cap the likelihood field at this value (None: no cap). The field sums
        its cells' blurred weights, so a surface seen many times (its hits
        spread over a band of cells) reads higher than one seen a few times
        (a line one cell thick reads 1): returns are drawn towards the
        better-mapped side. 1 makes every surface's ridge alike (see
        docs/pose.md, *Without odometry*).
    """

    window_xy_cm: float = 20.0
    window_theta_deg: float = 15.0
    theta_step_deg: float | None = None
    sigma_cm: float = 5.0
    occupied_logodds: float = 0.5
    coarse_cells: int = 3
    refine_iterations: int = 6
    cov_cells: int = 3
    cov_steps: int = 2
    cov_temperature: float = 1.0
    prior_weight: float = 0.05
    min_score: float = 0.55
    min_points: int = 10
    min_occupied: int = 10
    max_std_cm: float = 7.0
    max_std_deg: float = 2.0
    field_cap: float | None = None

    def validate(self) -> "MatcherSettings":
        def pos(name, lo_open=True):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > 0 if lo_open else v >= 0)):
                raise ValueError(f"matcher {name} must be {'>' if lo_open else '>='} 0, got {v!r}")
        for n in ("window_xy_cm", "window_theta_deg", "sigma_cm", "cov_temperature", "max_std_cm", "max_std_deg"):
            pos(n)
        for n in ("refine_iterations", "cov_cells", "cov_steps", "min_points", "min_occupied", "min_score",
                  "prior_weight"):
            pos(n, lo_open=False)
        if self.theta_step_deg is not None:
            pos("theta_step_deg")
        if self.field_cap is not None:
            pos("field_cap")
        if int(self.coarse_cells) != self.coarse_cells or self.coarse_cells < 1:
            raise ValueError(f"matcher coarse_cells must be a whole number >= 1, got {self.coarse_cells!r}")
        if not math.isfinite(self.occupied_logodds):
            raise ValueError(f"matcher occupied_logodds must be finite, got {self.occupied_logodds!r}")
        return self


@dataclass
class MatchResult:
    """What a match found and what the gate made of it.

    Attributes
    ----------
    pose : (3,) ndarray
        The pose to use: the match, the prior (poor match), or the match
        across the flat direction only (ill-constrained).
    matched_pose : (3,) ndarray
        The search's (and refinement's) best pose, whatever the verdict.
    prior : (3,) ndarray
    score : float
        Mean likelihood-field value of the returns at ``matched_pose`` (0..1).
    covariance : (3, 3) ndarray
        Of (x_cm, y_cm, theta_rad) at the best pose.
    verdict : str
        One of :data:`VERDICTS`.
    reason : str
        Why, in words ("" when ok).
    accepted : bool
        True when ``pose`` takes anything from the match.
    flat_direction_deg : float or None
        World direction of the least constrained translation (ill-constrained).
    n_points : int
    stats : dict
        Blocks opened, poses scored, Gauss-Newton steps kept, occupied cells in reach.
    """

    pose: np.ndarray
    matched_pose: np.ndarray
    prior: np.ndarray
    score: float
    covariance: np.ndarray
    verdict: str
    reason: str
    accepted: bool
    flat_direction_deg: float | None = None
    n_points: int = 0
    stats: dict = field(default_factory=dict)

    @property
    def std(self) -> tuple[float, float, float]:
        """Standard deviations along the covariance's translation axes (largest first, cm) and of the heading (deg)."""
        ev = np.linalg.eigvalsh(self.covariance[:2, :2])
        return (float(math.sqrt(max(ev[1], 0.0))), float(math.sqrt(max(ev[0], 0.0))),
                float(math.degrees(math.sqrt(max(self.covariance[2, 2], 0.0)))))


# --------------------------------------------------------------------------
# Python side
# --------------------------------------------------------------------------
def theta_offsets(settings: MatcherSettings, cell_cm: float, reach_cm: float) -> np.ndarray:
    """Heading offsets searched, symmetric about 0, ascending (radians)."""
    if settings.theta_step_deg is not None:
        step = math.radians(settings.theta_step_deg)
    else:
        step = 2.0 * math.asin(min(1.0, cell_cm / (2.0 * max(reach_cm, cell_cm))))
    half = math.radians(settings.window_theta_deg)
    m = int(math.ceil(half / step - 1e-9))
    return _steps(m) * step


@functools.lru_cache(maxsize=64)
def _steps(m: int) -> np.ndarray:
    a = np.arange(-m, m + 1)
    a.setflags(write=False)
    return a


#: Settings already checked, by identity (a frozen dataclass's hash walks every field on each scan).
_VALIDATED: dict[int, MatcherSettings] = {}


def _validated(settings: MatcherSettings) -> MatcherSettings:
    # settings are frozen: checked once, not on every scan
    if _VALIDATED.get(id(settings)) is not settings:
        settings.validate()
        if len(_VALIDATED) > 64:
            _VALIDATED.clear()
        _VALIDATED[id(settings)] = settings  # the reference keeps the id from being reused
    return settings


def match_points(grid: OccupancyGrid, points_xy, prior, settings: MatcherSettings | None = None,
                 *, log_odds=None) -> MatchResult:
    """Match end points (robot frame) against a map, around a prior pose.

    Parameters
    ----------
    grid : OccupancyGrid
        The map (its frame; its log-odds unless ``log_odds`` is given).
    points_xy : (m, 2) array_like
        Returns' end points in the robot frame at the scan's stamp (cm).
    prior : (3,) array_like
        (x_cm, y_cm, theta_rad), e.g. odometry.
    settings : MatcherSettings
    log_odds : (H, W) ndarray, optional
        Values to read instead of ``grid.log_odds`` (same frame), e.g. a submap.
    """
    s = _validated(settings or MatcherSettings())
    prior = np.asarray(prior, dtype=float).reshape(3).copy()
    P = np.ascontiguousarray(points_xy, dtype=np.float64).reshape(-1, 2)
    px, py = np.empty(len(P)), np.empty(len(P))
    # the finite points' x and y apart, and their largest distance (np.hypot's), in one pass
    n, reach = finite_points(P, px, py)
    px, py = px[:n], py[:n]
    cell = float(grid.cell_cm)
    if n < max(s.min_points, 1):
        eye = np.diag([s.window_xy_cm ** 2, s.window_xy_cm ** 2, math.radians(s.window_theta_deg) ** 2])
        return MatchResult(prior.copy(), prior.copy(), prior, 0.0, eye, "too_few_points",
                           f"{n} returns, fewer than {s.min_points}", False, n_points=n)
    offsets = theta_offsets(s, cell, float(reach))
    W = max(int(round(s.window_xy_cm / cell)), 1)
    lo = grid.log_odds if log_odds is None else log_odds
    out = np.zeros(_N_OUT)
    match_kernel(np.ascontiguousarray(lo, dtype=np.float64), float(grid.x0_cm), float(grid.y0_cm), cell,
                  float(s.occupied_logodds), px, py,
                  prior, W, offsets, float(s.sigma_cm), int(s.coarse_cells), int(s.refine_iterations),
                  int(s.cov_cells), int(s.cov_steps), float(s.cov_temperature), float(s.prior_weight),
                  0.0 if s.field_cap is None else float(s.field_cap), out)
    matched = out[_O_X:_O_T + 1].copy()  # x, y, theta lie side by side
    cov = out[_O_COV:_O_COV + 9].reshape(3, 3).copy()
    score = float(out[_O_SCORE])
    stats = {"blocks_opened": int(out[_O_BLOCKS]), "poses_scored": int(out[_O_EVALS]),
             "gauss_newton_steps": int(out[_O_GN]), "occupied_cells": int(out[_O_OCC]),
             "search_score": float(out[_O_RAW]), "headings": len(offsets), "window_cells": W,
             "beyond_window": bool(out[_O_EDGE])}
    res = MatchResult(matched, matched, prior, score, cov, "ok", "", True, n_points=n, stats=stats)
    return gate(res, s)


def _largest_axis(cov) -> tuple[float, float]:
    """Largest eigenvalue of the translation block and its eigenvector's angle (closed form)."""
    a, b, _, d = np.asarray(cov, dtype=float)[:2, :2].ravel().tolist()
    m = 0.5 * (a + d)
    r = math.hypot(0.5 * (a - d), b)
    return m + r, 0.5 * math.atan2(2.0 * b, a - d)


def gate(res: MatchResult, s: MatcherSettings) -> MatchResult:
    """Decide what of a match to use (see the module's docstring); fills verdict, reason, pose."""
    prior = res.prior
    st = res.stats
    lam, ang = _largest_axis(res.covariance)
    std_max = math.sqrt(max(lam, 0.0))
    std_th = math.degrees(math.sqrt(max(float(res.covariance[2, 2]), 0.0)))

    def fallback(verdict, reason):
        return replace(res, pose=prior.copy(), verdict=verdict, reason=reason, accepted=False)

    if st.get("occupied_cells", 0) < s.min_occupied:
        return fallback("no_map", f"{st.get('occupied_cells', 0)} occupied cells within reach, "
                                  f"fewer than {s.min_occupied}")
    if res.score < s.min_score:
        return fallback("poor", f"score {res.score:.2f} below {s.min_score:.2f}")
    if std_max > s.max_std_cm or std_th > s.max_std_deg:
        flat = np.array([math.cos(ang), math.sin(ang)])
        direction = math.degrees(math.atan2(flat[1], flat[0])) % 180.0
        if std_th > s.max_std_deg:
            return replace(fallback("ill_constrained", f"heading std {std_th:.1f} deg above {s.max_std_deg:g}"),
                           flat_direction_deg=direction)
        # keep the prior along the flat direction, take the match across it
        d = res.matched_pose[:2] - prior[:2]
        across = d - flat * float(flat @ d)
        pose = np.array([prior[0] + across[0], prior[1] + across[1], res.matched_pose[2]])
        return replace(res, pose=pose, verdict="ill_constrained", accepted=True, flat_direction_deg=direction,
                       reason=f"std {std_max:.1f} cm along {direction:.0f} deg above {s.max_std_cm:g} cm: "
                              "only the direction across it is corrected")
    if st.get("beyond_window", False):
        return fallback("poor", "the best pose lies beyond the search window")
    return res



#: Hits after which a cell of a :class:`HitMap` counts as a sure surface.
HIT_LOGODDS_PER_HIT = math.log(3.0)


class HitMap:
    """The returns' end points counted per cell, in a grid of its own that grows.

    The Bayesian grid's occupied layer lies behind the surfaces (the cell in
    front of a wall is crossed by other beams and stays free), so a match on
    it pulls every scan half a cell towards the surfaces it sees, and
    scan-to-map tracking adds that up scan after scan. The end points
    themselves spread on both sides of the surface, so the blurred count's
    ridge lies on it. ``grid.log_odds`` holds the counts as log-odds
    (``HIT_LOGODDS_PER_HIT`` per hit), ready for :func:`match_points`.
    """

    def __init__(self, cell_cm: float = 5.0, x0_cm: float = 0.0, y0_cm: float = 0.0,
                 shape=(64, 64), max_cells: int = 4001):
        self.grid = OccupancyGrid(shape, cell_cm, x0_cm, y0_cm)
        self.max_cells = int(max_cells)
        self.n_scans = 0
        # the compiled pass's scratch: cells of one scan's points, their box
        self._rows = self._cols = np.empty(0, dtype=np.int64)
        self._box = np.empty(4, dtype=np.int64)

    def add(self, pose, points_xy) -> None:
        """Count a scan's end points (robot frame) seen from ``pose``."""
        x, y, t = np.asarray(pose, dtype=float).reshape(3).tolist()
        P = np.ascontiguousarray(points_xy, dtype=np.float64).reshape(-1, 2)
        self.n_scans += 1
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(t)):
            return  # an absurd pose: the scan is not counted
        g = self.grid
        if len(self._rows) < len(P):
            self._rows = np.empty(len(P), dtype=np.int64)
            self._cols = np.empty(len(P), dtype=np.int64)
        box = self._box
        # one compiled pass: se2.transform_points and world_to_cell's arithmetic, point for point
        n = hit_cells(P, x, y, math.cos(t), math.sin(t), float(g.x0_cm), float(g.y0_cm), float(g.cell_cm),
                      self._rows, self._cols, box)
        if n == 0:
            return
        r0, r1, q0, q1 = box.tolist()
        h, w = g.log_odds.shape
        dr = dq = 0
        if r0 < 0 or q0 < 0 or r1 >= h or q1 >= w:
            try:
                dr, dq = g.grow_to_include(r0, r1 + 1, q0, q1 + 1, max_cells=self.max_cells)
            except ValueError:
                return  # an absurd pose: the scan is not counted
        add_at_shifted(g.log_odds, self._rows, self._cols, n, dr, dq, HIT_LOGODDS_PER_HIT)
