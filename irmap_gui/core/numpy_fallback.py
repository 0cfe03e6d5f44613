"""The mapper's kernels in plain numpy: what maps while numba compiles the real ones.

With an empty numba cache the compiled scan kernel takes 15-50 s to build on
a 2-core machine. The GUI does not wait for it: until it is ready
(:func:`use_until_compiled` ... :func:`compiled_ready`) the mapper calls the
functions here, which compute the same model (eqs. 8-12, eq. 7, the inverse
and direct baselines) on the same cells, from the same arguments, into the
same grid and :class:`Workspace`, so the compiled kernel takes over from the
next scan on and the map goes on. The cells are the same (the traversal
repeats the kernel's floating-point steps); the values agree to ulps
(``numpy.exp`` and ``numpy.log`` instead of the kernel's own, a sum of logs
instead of a product folded into one log), well within the tolerance the
kernel's own tests allow (``rtol=1e-9``).

Nothing here imports numba: the first map does not wait for its import
either. It is some ten times slower than the compiled kernel, which is
enough for a scanner's rate, not for replaying a log as fast as possible.
The command line never uses it (its output stays the compiled kernel's,
bit for bit).

The codes and the two containers (:class:`KernelModel`, :class:`Workspace`)
are those of :mod:`irmap_gui.core.kernels`, repeated here so that they can
be built without numba; a test checks that both agree.
"""

from __future__ import annotations

import math
import threading
from typing import NamedTuple

import numpy as np

# the codes of irmap_gui.core.kernels.codes (checked equal by the tests)
BEAM_RETURN = 0
BEAM_NO_RETURN = 1
BEAM_SKIP = 2
MODE_BAYES = 0
MODE_DIRECT = 1
MODE_INVERSE = 2
CODES = ("BEAM_RETURN", "BEAM_NO_RETURN", "BEAM_SKIP", "MODE_BAYES", "MODE_DIRECT", "MODE_INVERSE")

LOG_RATIO_LIMIT = 745.0
EXP_UNDERFLOW = -745.2
GAUSS_SCALE = 600
_LOG_SCALE = GAUSS_SCALE * math.log(2.0)
_COUNT_MAX = 4294967295

# -- the switch ------------------------------------------------------------------
_waiting = threading.Event()   # set: the compiled kernels are not ready, map here
_local = threading.local()     # .compiled: this thread calls the compiled ones anyway


def use_until_compiled() -> None:
    """From now on mappers use these functions, until :func:`compiled_ready`."""
    _waiting.set()


def compiled_ready() -> None:
    """The compiled kernels are ready: mappers call them from their next call on."""
    _waiting.clear()


def active() -> bool:
    """Whether the mapper should call these functions (in this thread)."""
    return _waiting.is_set() and not getattr(_local, "compiled", False)


class compiling_here:
    """Within this block, this thread calls the compiled kernels (their compile)."""

    def __enter__(self):
        self._before = getattr(_local, "compiled", False)
        _local.compiled = True
        return self

    def __exit__(self, *exc):
        _local.compiled = self._before
        return False


# -- the containers ----------------------------------------------------------------
class KernelModel(NamedTuple):
    """:class:`irmap_gui.core.kernels.KernelModel`, field for field."""

    sig_a: float
    sig_b: float
    sig_c: float
    extent: float
    alpha: float
    r_max: float
    lo: float
    hi: float
    half: int
    mode: int
    hit_lo: float
    miss_lo: float


class Workspace:
    """:class:`irmap_gui.core.kernels.Workspace`, buffer for buffer (the compiled
    kernel takes this one, and these functions take that one)."""

    __slots__ = ("local", "touched", "touched_list", "touched_row", "p_cache",
                 "product", "tmp_e", "tmp_g", "tmp_bits", "beam_n", "beam_li", "beam_r",
                 "state", "region_out", "buffers")

    def __init__(self, window_cells: int, n_beams: int, m_cells: int):
        w2 = int(window_cells) ** 2
        self.local = np.zeros(w2, dtype=np.float64)
        self.touched = np.zeros(w2, dtype=np.uint8)
        self.touched_list = np.zeros(w2 + 1, dtype=np.int64)
        self.touched_row = np.zeros(w2 + 1, dtype=np.int64)
        self.p_cache = np.zeros(w2, dtype=np.float64)
        self.product = np.ones(w2, dtype=np.float64)
        self.tmp_e = np.zeros(w2, dtype=np.float64)
        self.tmp_g = np.zeros(w2, dtype=np.float64)
        self.tmp_bits = np.zeros(w2, dtype=np.int64)
        self.beam_n = np.zeros(n_beams, dtype=np.int64)
        self.beam_li = np.zeros((n_beams, m_cells), dtype=np.int64)
        self.beam_r = np.zeros((n_beams, m_cells), dtype=np.float64)
        self.state = np.zeros(8, dtype=np.int64)
        self.region_out = np.zeros(4, dtype=np.int64)
        self.buffers = (self.local, self.touched, self.touched_list, self.touched_row,
                        self.p_cache, self.product, self.tmp_e, self.tmp_g,
                        self.tmp_bits, self.beam_n, self.beam_li, self.beam_r, self.state,
                        self.region_out)

    def clear(self) -> None:
        self.local.fill(0.0)
        self.touched.fill(0)
        self.state[:] = 0


# -- readings ------------------------------------------------------------------------
def sensor_poses(poses, mount_x, mount_y, out):
    """:func:`irmap_gui.core.kernels.sensor_poses` (the same operations, so the same bits)."""
    for i in range(poses.shape[0]):
        t = float(poses[i, 2])
        c = math.cos(t)
        s = math.sin(t)
        out[0, i] = float(poses[i, 0]) + c * mount_x - s * mount_y
        out[1, i] = float(poses[i, 1]) + s * mount_x + c * mount_y
        out[2, i] = c
        out[3, i] = s


def nn_correct_cm(raw_cm, w1, b1, w2, b2, w3, b3, out):
    """:func:`irmap_gui.core.kernels.nn_correct_cm`, in the same order of operations."""
    w1 = [float(v) for v in w1]
    b1 = [float(v) for v in b1]
    w2a = [float(v) for v in w2[0]]
    w2b = [float(v) for v in w2[1]]
    b20, b21 = float(b2[0]), float(b2[1])
    w30, w31, b3 = float(w3[0]), float(w3[1]), float(b3)
    tanh = math.tanh
    for i, r in enumerate(raw_cm.tolist()):
        x = r / 100.0
        s0 = b20
        s1 = b21
        for k in range(6):
            t = tanh(w1[k] * x + b1[k])
            s0 += w2a[k] * t
            s1 += w2b[k] * t
        out[i] = (w30 * tanh(s0) + w31 * tanh(s1) + b3) * 100.0


def classify_readings(raw, use_nn, table, w1, b1, w2, b2, w3, b3, r_max, corrected, kind):
    """:func:`irmap_gui.core.kernels.classify_readings`, over arrays."""
    x = np.asarray(raw, dtype=np.float64)
    y = x.copy()
    nan = np.isnan(x)
    with np.errstate(invalid="ignore"):
        valid = ~nan & (x > 0.0) & (x <= 2.0 * r_max)
    if use_nn and valid.any():
        k = np.floor(x[valid] * 10.0 + 0.5)
        exact = (k < table.shape[0]) & (k / 10.0 == x[valid])
        vals = np.empty(k.shape)
        vals[exact] = table[k[exact].astype(np.int64)]
        if not exact.all():
            rest = np.empty(int((~exact).sum()))
            nn_correct_cm(x[valid][~exact], w1, b1, w2, b2, w3, b3, rest)
            vals[~exact] = rest
        y[valid] = vals
    with np.errstate(invalid="ignore"):
        good = valid & np.isfinite(y) & (y > 0.0)
    corrected[:] = np.where(good, y, np.nan)
    kind[:] = np.where(nan, BEAM_NO_RETURN,
                       np.where(good, np.where(y < r_max, BEAM_RETURN, BEAM_NO_RETURN), BEAM_SKIP))


def observed_box(log_odds, counts, out):
    """:func:`irmap_gui.core.kernels.observed_box`."""
    seen = (counts != 0) | (log_odds != 0.0)
    rows = np.flatnonzero(seen.any(axis=1))
    if rows.size == 0:
        out[:] = 0
        return
    cols = np.flatnonzero(seen.any(axis=0))
    out[:] = (rows[0], rows[-1] + 1, cols[0], cols[-1] + 1)


# -- a beam's cells ----------------------------------------------------------------------
def _axis(p0, d, cell, k):
    """Step, and the ray lengths of the first ``k`` crossings of one axis,
    accumulated one addition at a time as the kernel's traversal does."""
    i = math.floor(p0)
    if d > 0.0:
        first, delta, step = (i + 1.0 - p0) / d * cell, cell / d, 1
    elif d < 0.0:
        first, delta, step = (p0 - i) / (-d) * cell, cell / (-d), -1
    else:
        return 0, np.full(1, math.inf)
    t = np.full(k, delta)
    t[0] = first
    return step, np.cumsum(t)  # sequential sums: the kernel's t_max += t_delta


def trace_beam(u0, v0, du, dv, t_end, cell, r_max, row_lo, row_hi, col_lo, col_hi, rows, cols, rs):
    """:func:`irmap_gui.core.kernels.trace_beam`: the same cells in the same order."""
    r, c, d = _trace(u0, v0, du, dv, t_end, cell, r_max, row_lo, row_hi, col_lo, col_hi)
    n = min(r.size, rows.shape[0])
    rows[:n] = r[:n]
    cols[:n] = c[:n]
    rs[:n] = d[:n]
    return n


def _trace(u0, v0, du, dv, t_end, cell, r_max, row_lo, row_hi, col_lo, col_hi):
    t_stop = min(t_end, r_max + cell)
    k = int(t_stop / cell) + 3  # crossings of one axis up to t_stop, and one more
    step_c, tc = _axis(u0, du, cell, k)
    step_r, tr = _axis(v0, dv, cell, k)
    # the kernel steps the column only when its crossing comes strictly first:
    # rows before columns in a stable sort gives that order at ties
    t = np.concatenate((tr, tc))
    is_col = np.concatenate((np.zeros(tr.size, bool), np.ones(tc.size, bool)))
    order = np.argsort(t, kind="stable")
    t = t[order]
    is_col = is_col[order]
    n_steps = int(np.searchsorted(t, t_stop, side="right"))  # the first step past t_stop ends it
    is_col = is_col[:n_steps]
    col = np.empty(n_steps + 1, np.int64)
    row = np.empty(n_steps + 1, np.int64)
    col[0] = math.floor(u0)
    row[0] = math.floor(v0)
    col[1:] = step_c * is_col
    row[1:] = step_r * ~is_col
    col = np.cumsum(col)
    row = np.cumsum(row)
    dx = col + 0.5 - u0
    dy = row + 0.5 - v0
    rc = np.sqrt(dx * dx + dy * dy) * cell
    keep = (rc < r_max) & (row >= row_lo) & (row < row_hi) & (col >= col_lo) & (col < col_hi)
    return row[keep], col[keep], rc[keep]


def _sort_by_distance(rows, cols, rs, n):
    """:func:`irmap_gui.core.kernels._sort_by_distance` (stable)."""
    o = np.argsort(rs[:n], kind="stable")
    rows[:n] = rows[:n][o]
    cols[:n] = cols[:n][o]
    rs[:n] = rs[:n][o]


# -- the model ---------------------------------------------------------------------------
def _gauss(e):
    """``exp(e) 2^GAUSS_SCALE``, 0 where the kernel's is (``e <= EXP_UNDERFLOW``)."""
    with np.errstate(under="ignore"):
        g = np.where(e >= -708.0, np.ldexp(np.exp(e), GAUSS_SCALE), np.exp(e + _LOG_SCALE))
    g[e <= EXP_UNDERFLOW] = 0.0
    return g


def _safe_log(x):
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.log(x)
    out[x == 0.0] = -LOG_RATIO_LIMIT
    out[x == math.inf] = LOG_RATIO_LIMIT
    out[np.isnan(x)] = 0.0
    return out


def _return_ratios(r, p, z, sigma, alpha, r_max):
    """Eq. 12's ratios by the kernel's O(n) recursion (``eq12_ratios``, one lane)."""
    d = (r - z) * (1.0 / sigma)
    g = _gauss(-0.5 * d * d)
    rr = r / r_max
    pdet = 1.0 - rr * rr
    h = p * pdet + (1.0 - p) * (alpha * pdet)
    n = r.size
    u = np.empty(n)
    acc = 0.0
    gl, hl = g.tolist(), h.tolist()
    for j in range(n - 1, -1, -1):
        u[j] = acc
        acc = gl[j] * hl[j] + (1.0 - hl[j]) * acc
    q = np.empty(n)
    q[0] = 1.0
    np.cumprod(1.0 - h[:-1], out=q[1:])
    a = np.zeros(n)
    np.cumsum((g * h * q)[:-1], out=a[1:])
    pfal = alpha * pdet
    num = a + q * (g * pdet + (1.0 - pdet) * u)
    den = a + q * (g * pfal + (1.0 - pfal) * u)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = num / den
    ratio = np.where(den > 0.0, ratio, np.where(num > 0.0, math.inf, 1.0))
    return ratio


def _no_return_ratios(r, p, alpha, r_max):
    """The kernel's ``no_return_ratios``."""
    rr = r / r_max
    pd = 1.0 - rr * rr
    blocked = p * pd + (1.0 - p) * (alpha * pd) == 1.0
    others = int(blocked.sum()) - blocked
    return np.where(others > 0, 1.0, (1.0 - pd) / (1.0 - alpha * pd))


# -- the scan kernel -------------------------------------------------------------------
def map_scans(log_odds, counts, lattice, sensor, active, beam_cos, beam_sin, z_cm, kind,
              model, ws) -> None:
    """:func:`irmap_gui.core.kernels.map_scans`: the same arguments, the same effect."""
    cell, ref_x, ref_y, d_row, d_col = lattice
    sensor_x, sensor_y, sensor_cos, sensor_sin = sensor
    sig_a, sig_b, sig_c, extent, alpha, r_max, lo, hi, half, mode, hit_lo, miss_lo = model
    nrows, ncols = log_odds.shape
    wsize = 2 * half + 1
    bayes = mode == MODE_BAYES
    lo_flat = log_odds.reshape(-1)
    counts_flat = counts.reshape(-1)
    if not (np.shares_memory(lo_flat, log_odds) and np.shares_memory(counts_flat, counts)):
        raise ValueError("the grid's arrays must be contiguous")
    state, local, touched = ws.state, ws.local, ws.touched
    # one row of beam directions per scan (deskewed) or one for all
    beam_cos = np.atleast_2d(beam_cos)
    beam_sin = np.atleast_2d(beam_sin)
    inv_cell = 1.0 / cell
    box = [nrows, -1, ncols, -1]
    n_scans = 0
    act = np.flatnonzero(np.asarray(active, dtype=bool))
    last = int(act[-1]) if act.size else -1
    for s in act.tolist():
        nt_prev = int(state[0])
        old = ws.touched_list[:nt_prev]
        local[old] = 0.0
        touched[old] = 0
        u0 = (float(sensor_x[s]) - ref_x) * inv_cell + 0.5
        v0 = (ref_y - float(sensor_y[s])) * inv_cell + 0.5
        wr0 = math.floor(v0) - half
        wc0 = math.floor(u0) - half
        state[1] = wr0 + d_row
        state[2] = wc0 + d_col
        cs = float(sensor_cos[s])
        sn = float(sensor_sin[s])
        bc = beam_cos[s if beam_cos.shape[0] > 1 else 0]
        bs = beam_sin[s if beam_sin.shape[0] > 1 else 0]
        beams = []  # (kind, z, sigma, window indices, distances, hit cell or -1)
        for b in range(z_cm.shape[1]):
            kb = int(kind[s, b])
            if kb == BEAM_SKIP or (kb == BEAM_NO_RETURN and mode == MODE_DIRECT):
                continue
            wx = cs * float(bc[b]) - sn * float(bs[b])
            wy = sn * float(bc[b]) + cs * float(bs[b])
            z = float(z_cm[s, b])
            if kb == BEAM_RETURN:
                sigma = (sig_a * z + sig_b) * z + sig_c
                t_end = z + extent * sigma if bayes else z
                if t_end > r_max:
                    t_end = r_max
            else:
                sigma = 1.0
                t_end = r_max
            rows, cols, rs = _trace(u0, v0, wx, -wy, t_end, cell, r_max, -d_row, nrows - d_row,
                                    -d_col, ncols - d_col)
            if rows.size == 0:
                continue
            for i in (int(rows[0]) + d_row, int(rows[-1]) + d_row):
                box[0] = min(box[0], i)
                box[1] = max(box[1], i)
            for j in (int(cols[0]) + d_col, int(cols[-1]) + d_col):
                box[2] = min(box[2], j)
                box[3] = max(box[3], j)
            li = (rows - wr0) * wsize + (cols - wc0)
            gi = (rows + d_row) * ncols + (cols + d_col)
            hit = -1
            if kb == BEAM_RETURN and not bayes:
                end_col = math.floor(u0 + wx * z * inv_cell)
                end_row = math.floor(v0 - wy * z * inv_cell)
                if end_row == rows[-1] and end_col == cols[-1]:
                    hit = int(li[-1])
            if bayes:
                o = np.argsort(rs, kind="stable")
                li, gi, rs = li[o], gi[o], rs[o]
            beams.append((kb, z, sigma, li, gi, rs, hit))
        if beams:
            all_li = np.concatenate([bm[3] for bm in beams])
            all_gi = np.concatenate([bm[4] for bm in beams])
            cells, first, per_cell = np.unique(all_li, return_index=True, return_counts=True)
            o = np.argsort(first, kind="stable")  # the kernel lists cells as first met
            t_li, t_gi, t_n = cells[o], all_gi[first[o]], per_cell[o]
        else:
            t_li = t_gi = t_n = np.zeros(0, np.int64)
        nt = t_li.size
        # every beam's cell counts one observation (saturating, as the kernel's)
        c = counts_flat[t_gi].astype(np.int64) + t_n
        counts_flat[t_gi] = np.minimum(c, _COUNT_MAX).astype(counts_flat.dtype)
        touched[t_li] = 1
        ws.touched_list[:nt] = t_li
        # the flat grid index of each touched cell, in every mode (the kernel's)
        ws.touched_row[:nt] = t_gi
        if bayes:
            ws.p_cache[t_li] = 1.0 / (1.0 + np.exp(-lo_flat[t_gi]))
            ev = np.zeros(local.shape)
            for kb, z, sigma, li, _gi, rs, _hit in beams:
                p = ws.p_cache[li]
                if kb == BEAM_RETURN:
                    ratio = _return_ratios(rs, p, z, sigma, alpha, r_max)
                else:
                    ratio = _no_return_ratios(rs, p, alpha, r_max)
                ev[li] += _safe_log(ratio)  # a beam's cells are distinct
            e = ev[t_li]
            lo_flat[t_gi] = np.minimum(np.maximum(lo_flat[t_gi] + e, lo), hi)
            if s == last:
                local[t_li] = e
                state[0] = nt
            else:
                local[t_li] = 0.0
                touched[t_li] = 0
                state[0] = 0
            n_scans += 1
            continue
        local[t_li] = 1.0
        hits = [bm[6] for bm in beams if bm[6] >= 0]
        if hits:
            local[np.array(hits, dtype=np.int64)] = 2.0
        is_hit = local[t_li] == 2.0
        x = lo_flat[t_gi]
        if mode == MODE_INVERSE:
            x = x + np.where(is_hit, hit_lo, miss_lo)
        else:
            x = np.where(is_hit | (x >= hi), hi, lo)
        lo_flat[t_gi] = np.minimum(np.maximum(x, lo), hi)
        state[0] = nt
        n_scans += 1
    state[6] = n_scans
    if box[1] >= box[0]:
        ws.region_out[:] = (box[0], box[1] + 1, box[2], box[3] + 1)
    else:
        ws.region_out[:] = 0
