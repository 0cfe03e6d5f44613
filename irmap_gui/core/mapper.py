"""The mapper: scans + poses in, a log-odds occupancy grid out.

One step takes the robot's pose and the *raw* readings of one scan, corrects
them (eq. 2, ``correction="nn"``) or not (``"raw"``), builds the scan's local
map from the sensor model with every beam reading the map as it was before
the scan, adds it to the global grid (eq. 7, an addition in log-odds), clamps,
and returns the changed region so views redraw only that. The rules are
written out in ``docs/mapping.md``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from irmap_gui.core import numpy_fallback
from irmap_gui.core.corrector import PAPER_CORRECTOR, Corrector
from irmap_gui.core.grid import GROW_BLOCK, OccupancyGrid
from irmap_gui.core.region import EMPTY_REGION, Region  # noqa: F401  (re-exported)
from irmap_gui.core.scan import Pose
from irmap_gui.core.settings import (  # noqa: F401  (the mapper's names, re-exported)
    CORRECTIONS, MAPPINGS, NO_RETURN_RULES, OCTOMAP_CLAMP, OCTOMAP_HIT, OCTOMAP_MISS,
    MapperSettings, SettingsError, logit,
)
from irmap_gui.core.spec import SensorSpec
from irmap_gui.core.sweep import DESKEW_MAX_GAP_S, deskew_scan, sweep_of  # noqa: F401  (re-exported)


class _Kernels:
    """The kernels the mapper calls: numba's, imported on first use, or, while
    they compile in the background (the GUI's first start), the same functions
    in plain numpy (:mod:`irmap_gui.core.numpy_fallback`). Resolved at each
    call, so a mapper goes on with the compiled ones once they are ready."""

    def __getattr__(self, name):
        if name in numpy_fallback.CODES or numpy_fallback.active():
            return getattr(numpy_fallback, name)
        from irmap_gui.core import kernels as compiled

        return getattr(compiled, name)


kernels = _Kernels()

_MODE = {"bayes": kernels.MODE_BAYES, "direct": kernels.MODE_DIRECT,
         "inverse": kernels.MODE_INVERSE}




@dataclass
class MapperStats:
    """Counters of a mapping run.

    Attributes
    ----------
    scans : int
        Scans mapped.
    scans_skipped : int
        Scans not mapped: pose not finite, or the map would have to grow past
        ``max_size_cm``.
    beams_returned : int
        Beams with a return that were mapped.
    beams_no_return : int
        Beams with no return (or a corrected reading >= R_max); mapped only
        with ``no_return="pass"`` in the ``bayes`` and ``inverse`` mappings.
    beams_invalid : int
        Beams skipped for a reading that is no distance: negative, zero,
        infinite, absurd (> 2 R_max), or a corrector output that is not a
        positive number.
    grid_growths : int
        Times the grid grew.
    """

    scans: int = 0
    scans_skipped: int = 0
    beams_returned: int = 0
    beams_no_return: int = 0
    beams_invalid: int = 0
    grid_growths: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


def _as_ranges(ranges_cm) -> np.ndarray:
    try:
        return np.asarray(ranges_cm, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"scan ranges must be numbers in cm (NaN = no return), got {ranges_cm!r:.80}") from None


def _as_pose(pose) -> tuple[float, float, float]:
    if pose is None:  # no odometry yet: the scan is skipped (counted)
        return math.nan, math.nan, math.nan
    if isinstance(pose, Pose):
        return pose.x_cm, pose.y_cm, pose.theta_rad
    try:
        x, y, t = (float(v) for v in pose)
    except (TypeError, ValueError):
        raise ValueError(f"pose must be a Pose or (x_cm, y_cm, theta_rad), got {pose!r}") from None
    return x, y, t


class Mapper:
    """Occupancy-grid mapper of the paper (or of a baseline, by settings).

    Parameters
    ----------
    settings : MapperSettings, optional
        Validated here; defaults to ``MapperSettings()`` with the profile's
        R_max (``spec.r_max_cm``).
    corrector : Corrector or object with ``correct_cm``, optional
        Used when ``settings.correction == "nn"``; default the profile's
        (``spec.corrector``: the paper's network, or none).
    spec : SensorSpec
        Required (keyword): the scanner's profile: beam layout, eq. 1
        coefficients, default mounting, and which raw readings mean no
        return (made NaN before correction).
    threads : {1, 2}
        2: ``run`` maps a batch of ``bayes`` scans on two threads (a worker
        traces the next scans while this thread merges), the same map bit
        for bit (``docs/mapping.md``, Speed). Not a setting: no result
        depends on it.

    Attributes
    ----------
    grid : OccupancyGrid
        The global map. Its arrays are replaced when it grows (see
        :attr:`grid_generation`).
    stats : MapperStats
    grid_generation : int
        Increases whenever the grid's shape or frame changes (growth, reset,
        set_state): indices of earlier regions are then stale.
    last_raw_cm, last_corrected_cm : (n_beams,) ndarray or None
        The last mapped scan's readings before and after correction (NaN
        where there was no return or the reading was invalid).
    last_beam_kind : (n_beams,) ndarray of int8 or None
        ``kernels.BEAM_RETURN``, ``BEAM_NO_RETURN`` or ``BEAM_SKIP`` per beam.
    last_region : Region
        What the last step changed.
    """

    def __init__(self, settings: MapperSettings | None = None, corrector=None, *,
                 spec: SensorSpec, threads: int = 1):
        # no settings: the defaults with the profile's R_max (for the PB9-01, the defaults)
        if settings is None and spec.r_max_cm != MapperSettings.r_max_cm:
            settings = replace(MapperSettings(), r_max_cm=float(spec.r_max_cm))
        self.settings = (settings or MapperSettings()).validate()
        self.spec = spec
        # the profile names its default corrector: the paper's network or none
        self._identity = corrector is None and spec.corrector == "identity"
        self.corrector = PAPER_CORRECTOR if corrector is None else corrector
        self._marks = spec.marks_no_return
        s = self.settings
        a, b, c = (float(v) for v in spec.sigma_coeffs)
        # sigma must be positive on (0, R_max]: check the quadratic's minimum there
        cand = [1e-6, s.r_max_cm]
        if a != 0.0 and 0.0 < -b / (2 * a) < s.r_max_cm:
            cand.append(-b / (2 * a))
        if min(a * d * d + b * d + c for d in cand) <= 0.0 or not all(map(math.isfinite, (a, b, c))):
            raise ValueError(f"sensor sigma coefficients {spec.sigma_coeffs} give sigma <= 0 "
                             f"somewhere in (0, {s.r_max_cm:g}] cm")
        self._sigma = (a, b, c)
        mount = s.mount if s.mount is not None else spec.mount
        mount.validate()
        self.mount = mount
        angles = spec.beam_angles_rad + mount.theta_rad
        self._angles = angles
        self._beam_cos = np.ascontiguousarray(np.cos(angles))
        self._beam_sin = np.ascontiguousarray(np.sin(angles))
        # the kernel's rows of beam directions: one shared by every scan unless deskewed
        self._beam_rows = (self._beam_cos[None, :].copy(), self._beam_sin[None, :].copy())
        self._sweep = sweep_of(spec) if s.deskew else None
        self.n_beams = int(spec.n_beams)
        self._mode = _MODE[s.mapping]
        self._lo, self._hi = s.clamp_for_mapping
        self._hit = logit(s.inverse_hit)
        self._miss = logit(s.inverse_miss)
        self._half = s.window_half
        self._model = kernels.KernelModel(*self._sigma, float(s.extent_sigma), float(s.alpha),
                                          float(s.r_max_cm), self._lo, self._hi,
                                          self._half, self._mode, self._hit, self._miss)
        self._ref = (float(s.origin_cm[0]), float(s.origin_cm[1]))
        self._max_cells = int(math.floor(s.max_size_cm / s.cell_cm + 1e-9)) + 1
        m_cells = int(2.0 * s.r_max_cm / s.cell_cm) + 8
        self._ws = kernels.Workspace(s.window_cells, spec.n_beams, m_cells)
        if threads not in (1, 2):
            raise ValueError(f"threads must be 1 or 2, got {threads!r}")
        # run() of many bayes scans on two cores: the same map bit for bit
        self.threads = threads
        self._two = kernels.TwoThreads(spec.n_beams, m_cells, s.window_cells) if threads == 2 else None
        # the last scan's readings and what classify made of them
        self._classified_key, self._classified = None, None
        # eq. 2 compiled, with a table of every whole-millimetre reading up
        # to 2 R_max (readings from the wire are whole millimetres)
        self._nn = None
        w0 = np.zeros(6)
        self._nn_args = (False, np.zeros(1), w0, w0, np.zeros((2, 6)), np.zeros(2), np.zeros(2), 0.0)
        if s.correction == "nn" and self._identity:
            pass
        elif s.correction == "nn" and isinstance(self.corrector, Corrector):
            cr = self.corrector
            self._nn = (np.ascontiguousarray(cr.W1, dtype=float), np.ascontiguousarray(cr.b1, dtype=float),
                        np.ascontiguousarray(cr.W2, dtype=float), np.ascontiguousarray(cr.b2, dtype=float),
                        np.ascontiguousarray(cr.W3, dtype=float), float(cr.b3))
            mm = np.arange(int(20 * s.r_max_cm) + 1) / 10.0
            table = np.empty_like(mm)
            kernels.nn_correct_cm(mm, *self._nn, table)
            self._nn_args = (True, table) + self._nn
        elif s.correction == "nn" and not callable(getattr(self.corrector, "correct_cm", None)):
            raise ValueError(f"corrector {self.corrector!r} has no correct_cm(reading_cm) method")
        self.reset()

    # -- state -----------------------------------------------------------------
    def reset(self) -> None:
        """Empty map of the initial size and frame, counters at zero."""
        s = self.settings
        n = s.grid_cells
        self.grid = OccupancyGrid((n, n), s.cell_cm, s.origin_cm[0], s.origin_cm[1])
        self.stats = MapperStats()
        self.grid_generation = getattr(self, "grid_generation", -1) + 1
        self.last_raw_cm = None
        self.last_corrected_cm = None
        self.last_beam_kind = None
        self.last_pose = None
        self.last_region = EMPTY_REGION
        self.last_grew = False
        self._ws.clear()
        self._has_local = False
        self._last_shift = None
        # the last mapped scan's pose and time (the deskew's start), and the clock
        # for scans given without a time (one scan period apart)
        self._prev_pose = None
        self._prev_t = None
        self._clock, self._clock_n = 0.0, 0

    def get_state(self, *, compact: bool = False) -> dict:
        """The complete mapping state as plain values (arrays are copies).

        With ``compact``, the arrays hold only the bounding box of the cells
        that differ from an empty grid (``"shape"`` and ``"box"`` say where):
        the same state, at a fraction of the memory and time when the mapped
        part is small against the grid (a room in a 100 m map).
        """
        g = self.grid
        state = {
            "cell_cm": g.cell_cm,
            "x0_cm": g.x0_cm,
            "y0_cm": g.y0_cm,
            "stats": self.stats.as_dict(),
        }
        if self._sweep is not None and self._prev_pose is not None:
            # the next scan's deskew starts from here
            state["deskew_from"] = [*map(float, self._prev_pose), float(self._prev_t), float(self._clock),
                                    int(self._clock_n)]
        if not compact:
            state["log_odds"] = g.log_odds.copy()
            state["counts"] = g.counts.copy()
            return state
        box = np.zeros(4, dtype=np.int64)
        kernels.observed_box(g.log_odds, g.counts, box)
        r0, r1, c0, c1 = (int(v) for v in box)
        state["shape"] = tuple(int(v) for v in g.log_odds.shape)
        state["box"] = (r0, r1, c0, c1)
        state["log_odds"] = g.log_odds[r0:r1, c0:c1].copy()
        state["counts"] = g.counts[r0:r1, c0:c1].copy()
        return state

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s result (arrays are copied in)."""
        try:
            lo = np.array(state["log_odds"], dtype=np.float64)
            co = np.array(state["counts"])
            if "box" in state or "shape" in state:
                lo, co = _expand_box(state["shape"], state["box"], lo, co)
            cell = float(state["cell_cm"])
            x0 = float(state["x0_cm"])
            y0 = float(state["y0_cm"])
            st = MapperStats(**state.get("stats", {}))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"mapper state is incomplete or malformed: {exc}") from None
        if lo.ndim != 2 or co.shape != lo.shape:
            raise ValueError(f"mapper state: log_odds {lo.shape} and counts {co.shape} must be one 2-D shape")
        if cell != self.settings.cell_cm:
            raise ValueError(f"mapper state has cells of {cell:g} cm, the settings {self.settings.cell_cm:g} cm")
        if not np.all(np.isfinite(lo)) or not (math.isfinite(x0) and math.isfinite(y0)):
            raise ValueError("mapper state holds non-finite values")
        for name, off in (("x0_cm", (self._ref[0] - x0) / cell), ("y0_cm", (y0 - self._ref[1]) / cell)):
            if abs(off - round(off)) > 1e-6:
                raise ValueError(f"mapper state: {name} is not on this mapper's cell lattice "
                                 f"(origin {self._ref}, cells of {cell:g} cm)")
        if co.dtype != np.uint32:
            if co.size and (co.min() < 0 or co.max() > np.iinfo(np.uint32).max):
                raise ValueError("mapper state: counts out of range")
            co = co.astype(np.uint32)
        g = OccupancyGrid.__new__(OccupancyGrid)
        g.cell_cm, g.x0_cm, g.y0_cm = cell, x0, y0
        g.log_odds = np.clip(lo, self._lo, self._hi)
        g.counts = np.ascontiguousarray(co)
        self.grid = g
        self.stats = st
        self._prev_pose = self._prev_t = None
        frm = state.get("deskew_from")
        if frm is not None:
            try:
                x, y, t, pt, clock, count = (float(v) for v in frm)
            except (TypeError, ValueError):
                raise ValueError(f"mapper state: deskew_from {frm!r} is not "
                                 "(x, y, theta, t, clock, count)") from None
            self._prev_pose, self._prev_t = np.array([x, y, t]), pt
            self._clock, self._clock_n = clock, int(count)
        self.grid_generation += 1
        self.last_region = EMPTY_REGION
        self._has_local = False

    def copy(self) -> "Mapper":
        """An independent mapper with the same settings, corrector and state."""
        m = Mapper(self.settings, self.corrector, spec=self.spec, threads=self.threads)
        m.set_state(self.get_state())
        return m

    # -- readings --------------------------------------------------------------
    def classify(self, ranges_cm):
        """Correct one or more scans' raw readings and class every beam.

        Parameters
        ----------
        ranges_cm : (n_beams,) or (N, n_beams) array_like
            Raw readings (cm); NaN = no return.

        Returns
        -------
        corrected : ndarray of float64, same shape
            Corrected readings; NaN where the raw reading was NaN or invalid.
        kind : ndarray of int8, same shape
            ``kernels.BEAM_RETURN`` / ``BEAM_NO_RETURN`` / ``BEAM_SKIP``
            (``BEAM_SKIP`` = invalid here; the no-return rule is applied later).
        """
        raw = _as_ranges(ranges_cm)
        if raw.shape[-1:] != (self.n_beams,) or raw.ndim not in (1, 2):
            raise ValueError(f"a scan must have {self.n_beams} ranges, got an array of shape {raw.shape}")
        # the pose stage corrects a scan for its end points and the mapper again
        # for the map: the same readings (bit for bit) give the last answer again
        key = raw.tobytes() if raw.ndim == 1 else None
        if key is not None and key == self._classified_key:
            return self._classified[0].copy(), self._classified[1].copy()
        if self._marks:
            # the scanner's error codes and "nothing in range" values are no return
            raw = self.spec.ranges_to_cm(raw)
        r_max = self.settings.r_max_cm
        flat = np.ascontiguousarray(raw.reshape(-1))
        corrected = np.empty(flat.shape)
        kind = np.empty(flat.shape, dtype=np.int8)
        if self.settings.correction == "raw" or self._nn is not None or self._identity:
            kernels.classify_readings(flat, *self._nn_args, r_max, corrected, kind)
        else:
            # a corrector of another kind: class the raw readings, then
            # correct the valid ones in numpy and class them again
            kernels.classify_readings(flat, *self._nn_args, r_max, corrected, kind)
            ok = (kind != kernels.BEAM_SKIP) & ~np.isnan(flat)
            if ok.any():
                vals = corrected[ok]
                out = np.asarray(self.corrector.correct_cm(vals), dtype=np.float64)
                if out.shape != vals.shape:
                    raise ValueError(f"corrector returned shape {out.shape} for {vals.shape} readings")
                with np.errstate(invalid="ignore"):
                    good = np.isfinite(out) & (out > 0.0)
                corrected[ok] = np.where(good, out, np.nan)
                kind[ok] = np.where(good, np.where(out < r_max, kernels.BEAM_RETURN,
                                                   kernels.BEAM_NO_RETURN), kernels.BEAM_SKIP)
        corrected = corrected.reshape(raw.shape)
        kind = kind.reshape(raw.shape)
        if key is not None:
            self._classified_key, self._classified = key, (corrected.copy(), kind.copy())
        return corrected, kind

    def _sensor_poses(self, P) -> np.ndarray:
        """(4, N) sensor x, y, cos and sin of heading for (N, 3) robot poses."""
        out = np.empty((4, P.shape[0]))
        kernels.sensor_poses(np.ascontiguousarray(P, dtype=np.float64), self.mount.x_cm, self.mount.y_cm, out)
        return out

    def sensor_pose(self, pose) -> tuple[float, float, float]:
        """World pose (x_cm, y_cm, heading_rad) of the sensor for a robot pose
        (the heading of the sensor's frame without the mount's own angle,
        which the beam directions carry)."""
        x, y, t = _as_pose(pose)
        out = self._sensor_poses(np.array([[x, y, t]]))
        return float(out[0, 0]), float(out[1, 0]), t

    def _shift(self) -> tuple[int, int]:
        """Grid index of the reference cell (the initial grid's cell (0, 0))."""
        g = self.grid
        return (int(round((g.y0_cm - self._ref[1]) / g.cell_cm)),
                int(round((self._ref[0] - g.x0_cm) / g.cell_cm)))

    def _sensor_cells(self, sx, sy):
        """Grid cells of sensor positions, with the kernel's arithmetic."""
        inv = 1.0 / self.settings.cell_cm
        d_row, d_col = self._shift()
        col = np.floor((np.asarray(sx, dtype=float) - self._ref[0]) * inv + 0.5).astype(np.int64) + d_col
        row = np.floor((self._ref[1] - np.asarray(sy, dtype=float)) * inv + 0.5).astype(np.int64) + d_row
        return row, col

    def window(self, pose) -> Region:
        """The local map's block for a robot pose, in current grid indices
        (may reach outside the grid)."""
        sx, sy, _ = self.sensor_pose(pose)
        r, c = (int(v) for v in self._sensor_cells(sx, sy))
        h = self._half
        return Region(r - h, r + h + 1, c - h, c + h + 1)

    # -- mapping ---------------------------------------------------------------
    def step(self, pose, ranges_cm, t_s: float | None = None) -> Region:
        """Map one scan.

        Parameters
        ----------
        pose : Pose or (x_cm, y_cm, theta_rad) or None
            Robot pose (odometry, taken as exact). None or a non-finite pose
            skips the scan (counted in ``stats.scans_skipped``).
        ranges_cm : (n_beams,) array_like
            Raw readings in cm, beam 0 rightmost; NaN = no return.
        t_s : float, optional
            The scan's time stamp, for ``settings.deskew`` (the motion since
            the previous scan per second); default one scan period
            (``spec.scan_period_s``) after the previous scan.

        Returns
        -------
        Region
            Cells changed, in the grid's indices after this step (the grid may
            have grown: see :attr:`last_grew`). Empty when the scan was skipped.
        """
        x, y, t = _as_pose(pose)
        raw = _as_ranges(ranges_cm)
        corrected, kind = self.classify(raw)
        self.last_grew = False
        stamp = self._stamps(None if t_s is None else [t_s], 1)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(t)) or abs(x) > 1e9 or abs(y) > 1e9:
            self.stats.scans_skipped += 1
            self.last_region = EMPTY_REGION
            return EMPTY_REGION
        P = np.array([[x, y, t]])
        pose4 = self._sensor_poses(P)
        # the sensor's cell with the kernel's arithmetic (Python floats are
        # the same IEEE doubles)
        inv = 1.0 / self.settings.cell_cm
        d_row, d_col = self._shift()
        col = math.floor((float(pose4[0, 0]) - self._ref[0]) * inv + 0.5) + d_col
        row = math.floor((self._ref[1] - float(pose4[1, 0])) * inv + 0.5) + d_row
        h = self._half
        if not self._make_room(row - h, row + h + 1, col - h, col + h + 1):
            self.stats.scans_skipped += 1
            self.last_region = EMPTY_REGION
            return EMPTY_REGION
        region = self._map(P, corrected[None, :], kind[None, :], pose4=pose4, times=stamp)
        self.last_raw_cm = raw.copy()
        self.last_corrected_cm = corrected
        self.last_beam_kind = kind
        self.last_pose = Pose(x, y, t)
        return region

    def run(self, poses, ranges_cm, times_s=None) -> Region:
        """Map many scans in order: the same result as ``step`` on each.

        Parameters
        ----------
        poses : (N, 3) array_like or sequence of Pose
            Robot poses (x_cm, y_cm, theta_rad).
        ranges_cm : (N, n_beams) array_like
            Raw readings (cm), NaN = no return.
        times_s : (N,) array_like, optional
            The scans' time stamps, for ``settings.deskew``; default one scan
            period apart (as ``step``'s ``t_s``).

        Returns
        -------
        Region
            Union of the cells changed, in the grid's indices at the end.
        """
        if isinstance(poses, np.ndarray):
            P = np.asarray(poses, dtype=np.float64)
        else:
            P = np.array([_as_pose(p) for p in poses], dtype=np.float64)
        if P.ndim != 2 or P.shape[1:] != (3,):
            if P.size == 0:
                P = P.reshape(0, 3)
            else:
                raise ValueError(f"poses must be (N, 3): x_cm, y_cm, theta_rad; got shape {P.shape}")
        raw = _as_ranges(ranges_cm)
        if raw.ndim != 2 or raw.shape[0] != P.shape[0]:
            raise ValueError(f"run needs one scan of ranges per pose: {P.shape[0]} poses, "
                             f"ranges of shape {raw.shape}")
        corrected, kind = self.classify(raw)
        self.last_grew = False
        if P.shape[0] == 0:
            return EMPTY_REGION
        times = self._stamps(times_s, P.shape[0])
        active = np.all(np.isfinite(P), axis=1) & np.all(np.abs(P[:, :2]) <= 1e9, axis=1)
        total = EMPTY_REGION
        if active.any():
            pose4 = self._sensor_poses(np.where(active[:, None], P, 0.0))
            rows, cols = self._sensor_cells(pose4[0][active], pose4[1][active])
            h = self._half
            grew_before = self.grid_generation
            if not self._make_room(int(rows.min()) - h, int(rows.max()) + h + 1,
                                   int(cols.min()) - h, int(cols.max()) + h + 1):
                # the batch as a whole does not fit: scan by scan, skipping what cannot
                for i in range(P.shape[0]):
                    gen = self.grid_generation
                    region = self.step(P[i], raw[i], float(times[i]))
                    if self.grid_generation != gen and self._last_shift is not None:
                        total = total.shifted(*self._last_shift)
                    total = total.union(region)
                self.last_grew = self.grid_generation != grew_before
                self.last_region = total
                return total
            total = self._map(P, corrected, kind, active=active, times=times)
            last = int(np.flatnonzero(active)[-1])
            self.last_raw_cm = raw[last].copy()
            self.last_corrected_cm = corrected[last]
            self.last_beam_kind = kind[last]
            self.last_pose = Pose(*P[last])
        self.stats.scans_skipped += int((~active).sum())
        return total

    def _make_room(self, row0, row1, col0, col1) -> bool:
        """Grow the grid so the block fits; False if it would pass max size."""
        if self.grid.contains(row0, row1, col0, col1):
            self._last_shift = None
            return True
        try:
            d = self.grid.grow_to_include(row0, row1, col0, col1, GROW_BLOCK, self._max_cells)
        except ValueError:
            return False
        self._last_shift = d
        self.stats.grid_growths += 1
        self.grid_generation += 1
        self.last_grew = True
        return True

    def _stamps(self, times_s, n: int) -> np.ndarray:
        """(n,) time stamps of the next ``n`` scans (the given ones, or one scan
        period apart after the last), the clock moved to the last."""
        if times_s is None:
            # counted from the last given stamp, so that steps and a run agree to the bit
            k = self._clock_n + np.arange(1, n + 1)
            t = self._clock + float(self.spec.scan_period_s) * k
            self._clock_n += n
            return t
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        if t.shape != (n,):
            raise ValueError(f"{n} scans need {n} time stamps, got {t.shape[0]}")
        if n:
            self._clock, self._clock_n = float(t[-1]), 0
        return t

    def _deskewed(self, P, active, times, z, kind):
        """The kernel's beam directions (cos, sin) and readings for these scans.

        Without ``deskew``: one shared row of directions, the readings as
        they are. With it, one row per scan: each beam's sensor pose at its
        own moment of the sweep (constant velocity since the previous mapped
        scan, whose pose and time are kept), and each return re-expressed
        from the sensor's position at the stamp (direction and range to the
        same end point), so that the kernel, which traces every beam of a
        scan from one origin, maps the scan unbent.
        """
        if self._sweep is None:
            return self._beam_rows[0], self._beam_rows[1], z
        sweep, unit = self._sweep
        idx = np.flatnonzero(active)
        if idx.size == 0:
            return self._beam_rows[0], self._beam_rows[1], z
        cur = P[idx]
        t = times[idx]
        prev = np.empty_like(cur)
        prev_t = np.empty_like(t)
        prev[1:], prev_t[1:] = cur[:-1], t[:-1]
        if self._prev_pose is None:
            prev[0], prev_t[0] = cur[0], math.nan
        else:
            prev[0], prev_t[0] = self._prev_pose, self._prev_t
        self._prev_pose = cur[-1].copy()
        self._prev_t = float(t[-1])
        dt = t - prev_t
        ok = (dt > 0.0) & (dt <= DESKEW_MAX_GAP_S)
        if not ok.any():
            return self._beam_rows[0], self._beam_rows[1], z
        z = z.copy()
        cos_rows = np.repeat(self._beam_rows[0], P.shape[0], axis=0)
        sin_rows = np.repeat(self._beam_rows[1], P.shape[0], axis=0)
        # scan by scan, so that a run computes what steps compute, to the bit
        for j in np.flatnonzero(ok):
            s = int(idx[j])
            row = deskew_scan(prev[j], cur[j], float(dt[j]), sweep, unit, self._angles, self.mount,
                              z[s], kind[s] == kernels.BEAM_RETURN)
            if row is not None:
                cos_rows[s], sin_rows[s], z[s] = row
        return cos_rows, sin_rows, z

    def _map(self, P, corrected, kind, active=None, pose4=None, times=None) -> Region:
        s = self.settings
        n = P.shape[0]
        if active is None:
            active = np.ones(n, dtype=np.bool_)
        per_kind = np.bincount(kind[active].ravel(), minlength=3)
        self.stats.beams_returned += int(per_kind[kernels.BEAM_RETURN])
        self.stats.beams_no_return += int(per_kind[kernels.BEAM_NO_RETURN])
        self.stats.beams_invalid += int(per_kind[kernels.BEAM_SKIP])
        if s.no_return == "skip" and per_kind[kernels.BEAM_NO_RETURN]:
            kind = np.where(kind == kernels.BEAM_NO_RETURN, kernels.BEAM_SKIP, kind).astype(np.int8)
        if pose4 is None:
            pose4 = self._sensor_poses(P)
        # the kernel reads z only where kind == BEAM_RETURN
        z = np.ascontiguousarray(corrected)
        kind = np.ascontiguousarray(kind)
        if times is None:
            times = self._stamps(None, n)
        beam_cos, beam_sin, z = self._deskewed(P, active, times, z, kind)
        g = self.grid
        d_row, d_col = self._shift()
        ws = self._ws
        args = (g.log_odds, g.counts, (g.cell_cm, self._ref[0], self._ref[1], d_row, d_col),
                pose4, np.ascontiguousarray(active), beam_cos, beam_sin, z, kind, self._model, ws)
        two = self._two
        if two is not None and self._mode == kernels.MODE_BAYES and n >= 2 * two.k_scans:
            two.map(*args)
        else:
            kernels.map_scans(*args)
        self.stats.scans += int(ws.state[6])
        self._has_local = ws.state[6] > 0
        r = ws.region_out
        region = Region(int(r[0]), int(r[1]), int(r[2]), int(r[3]))
        self.last_region = region
        return region

    @property
    def kernel_model(self) -> kernels.KernelModel:
        """The scan kernel's constants (sensor model, clamp, window, mode)."""
        return self._model

    def kernel_inputs(self, poses, ranges_cm) -> tuple:
        """What the scan kernel maps for these scans (every pose taken as
        valid), for other implementations of the same step to map the same:
        ``(lattice, sensor, beam_cos, beam_sin, z_cm, kind)`` as
        :func:`kernels.map_scans` takes them (the no-return rule applied)."""
        P = np.ascontiguousarray(poses, dtype=np.float64)
        corrected, kind = self.classify(ranges_cm)
        if self.settings.no_return == "skip":
            kind = np.where(kind == kernels.BEAM_NO_RETURN, kernels.BEAM_SKIP, kind).astype(np.int8)
        lattice = (self.grid.cell_cm, self._ref[0], self._ref[1], *self._shift())
        sensor = tuple(np.ascontiguousarray(a) for a in self._sensor_poses(P))
        return (lattice, sensor, self._beam_cos, self._beam_sin, np.ascontiguousarray(corrected),
                np.ascontiguousarray(kind))

    # -- the last scan's local map ---------------------------------------------
    def local_map(self):
        """The last scan's local map (its evidence, in log-odds per cell).

        Returns
        -------
        region : Region or None
            The window in current grid indices (None before any scan).
        local_log_odds : (h, w) ndarray of float64 or None
            Sum of the beams' log-ratios per cell (``bayes``); 0 where no beam
            passed. For ``inverse``/``direct``: the change written (hit/miss).
        """
        if not self._has_local:
            return None, None
        w = self.settings.window_cells
        wr0, wc0 = int(self._ws.state[1]), int(self._ws.state[2])
        vals = self._ws.local.reshape(w, w).copy()
        if self._mode != kernels.MODE_BAYES:
            touched = self._ws.touched.reshape(w, w).astype(bool)
            if self._mode == kernels.MODE_INVERSE:
                vals = np.where(vals == 2.0, self._hit, np.where(touched, self._miss, 0.0))
            else:
                vals = np.where(vals == 2.0, self._hi, np.where(touched, self._lo, 0.0))
        return Region(wr0, wr0 + w, wc0, wc0 + w), vals

    def beam_cells(self, pose, beam: int, z_cm: float):
        """The cells one beam updates, as the mapper chooses them.

        Parameters
        ----------
        pose : Pose or (x_cm, y_cm, theta_rad)
        beam : int
            Beam index.
        z_cm : float
            Corrected reading (cm); NaN or >= R_max for no return.

        Returns
        -------
        rows, cols : (n,) ndarray of int64
        r_cm : (n,) ndarray of float64
            Centre distances from the sensor, ascending (ties in traversal
            order) for ``bayes``; traversal order otherwise.
        """
        s = self.settings
        x, y, t = _as_pose(pose)
        sx, sy, c, sn = self._sensor_poses(np.array([[x, y, t]]))[:, 0]
        g = self.grid
        inv = 1.0 / g.cell_cm
        u0 = (sx - self._ref[0]) * inv + 0.5
        v0 = (self._ref[1] - sy) * inv + 0.5
        d_row, d_col = self._shift()
        wx = c * self._beam_cos[beam] - sn * self._beam_sin[beam]
        wy = sn * self._beam_cos[beam] + c * self._beam_sin[beam]
        if math.isnan(z_cm) or z_cm >= s.r_max_cm:
            t_end = s.r_max_cm
        else:
            a, b, cc = self._sigma
            sigma = (a * z_cm + b) * z_cm + cc
            t_end = min(z_cm + float(s.extent_sigma) * sigma if self._mode == kernels.MODE_BAYES else z_cm, s.r_max_cm)
        m = int(2.0 * s.r_max_cm / g.cell_cm) + 8
        rows = np.empty(m, np.int64)
        cols = np.empty(m, np.int64)
        rs = np.empty(m, np.float64)
        n = kernels.trace_beam(u0, v0, wx, -wy, t_end, g.cell_cm, s.r_max_cm,
                               -d_row, g.shape[0] - d_row, -d_col, g.shape[1] - d_col, rows, cols, rs)
        if self._mode == kernels.MODE_BAYES:
            kernels._sort_by_distance(rows, cols, rs, n)
        return rows[:n] + d_row, cols[:n] + d_col, rs[:n].copy()


def settings_with(settings: MapperSettings, **changes) -> MapperSettings:
    """A validated copy of ``settings`` with some fields changed."""
    return replace(settings, **changes).validate()


def _expand_box(shape, box, lo_box, co_box):
    """Full (log_odds, counts) arrays from a compact state's box (see ``get_state``)."""
    try:
        H, W = (int(v) for v in shape)
        r0, r1, c0, c1 = (int(v) for v in box)
    except (TypeError, ValueError):
        raise ValueError(f"mapper state: shape {shape!r} or box {box!r} is not a grid box") from None
    if not (H >= 1 and W >= 1 and 0 <= r0 <= r1 <= H and 0 <= c0 <= c1 <= W):
        raise ValueError(f"mapper state: box {box!r} does not fit a {H} x {W} grid")
    if lo_box.shape != (r1 - r0, c1 - c0) or co_box.shape != lo_box.shape:
        raise ValueError(f"mapper state: box {box!r} and its arrays {lo_box.shape}, "
                         f"{co_box.shape} do not agree")
    lo = np.zeros((H, W), dtype=np.float64)
    co = np.zeros((H, W), dtype=co_box.dtype if co_box.dtype.kind in "ui" else np.uint32)
    lo[r0:r1, c0:c1] = lo_box
    co[r0:r1, c0:c1] = co_box
    return lo, co
