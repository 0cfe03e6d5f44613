"""The matcher's compiled kernel: likelihood field, branch-and-bound search,
covariance, Gauss-Newton refinement (see :mod:`irmap_gui.core.pose.matcher`,
whose :func:`~irmap_gui.core.pose.matcher.match_points` is the way in).
"""

from __future__ import annotations

import math

import numba
import numpy as np

# layout of the kernel's output vector
_O_X, _O_Y, _O_T, _O_SCORE, _O_RAW, _O_COV = 0, 1, 2, 3, 4, 5  # cov: 9 values
_O_EDGE, _O_OCC, _O_BLOCKS, _O_EVALS, _O_GN = 14, 15, 16, 17, 18
_N_OUT = 19


@numba.njit(nogil=True, cache=True)
def beam_end_points(corrected, kind, return_code, cos_h, sin_h, x0, y0, r_min, r_max, out):
    """The returns' end points from the mount: ``out[j] = (x0 + r cos h, y0 + r sin h)``.

    Beam i counts when ``kind[i] == return_code`` and its corrected range is
    finite and in ``[r_min, r_max)``; the beams' directions ``h`` (sensor
    heading plus beam angle) and the sensor's position ``(x0, y0)`` are the
    scan's constants, so the arithmetic is
    :func:`~irmap_gui.core.pose.deskew.scan_points`' without deskew, beam for
    beam. Returns how many rows of ``out`` it filled.
    """
    m = 0
    for i in range(corrected.shape[0]):
        r = corrected[i]
        if kind[i] == return_code and math.isfinite(r) and r >= r_min and r < r_max:
            out[m, 0] = x0 + r * cos_h[i]
            out[m, 1] = y0 + r * sin_h[i]
            m += 1
    return m


@numba.njit(nogil=True, cache=True)
def finite_points(P, px, py):
    """The rows of (m, 2) ``P`` with both coordinates finite, into ``px``, ``py``; (count, largest np.hypot)."""
    n = 0
    reach = -math.inf
    for i in range(P.shape[0]):
        x = P[i, 0]
        y = P[i, 1]
        if math.isfinite(x) and math.isfinite(y):
            px[n] = x
            py[n] = y
            reach = max(reach, np.hypot(x, y))
            n += 1
    return n, reach


@numba.njit(nogil=True, cache=True)
def hit_cells(P, x, y, c, s, gx0, gy0, cell, rows, cols, box):
    """Cells of the finite robot-frame points ``P`` seen from ``(x, y)``, heading ``(c, s)``.

    The arithmetic of :func:`~irmap_gui.core.pose.se2.transform_points` and
    :meth:`~irmap_gui.core.grid.OccupancyGrid.world_to_cell`, point for
    point; ``box`` gets the rows' and columns' (min, max). Returns the count.
    """
    m = 0
    r0, r1, q0, q1 = 0, 0, 0, 0
    for i in range(P.shape[0]):
        px = P[i, 0]
        py = P[i, 1]
        if not (math.isfinite(px) and math.isfinite(py)):
            continue
        wx = x + c * px - s * py
        wy = y + s * px + c * py
        q = int(math.floor((wx - gx0) / cell + 0.5))
        r = int(math.floor((gy0 - wy) / cell + 0.5))
        if m == 0:
            r0, r1, q0, q1 = r, r, q, q
        else:
            r0, r1, q0, q1 = min(r0, r), max(r1, r), min(q0, q), max(q1, q)
        rows[m] = r
        cols[m] = q
        m += 1
    box[0], box[1], box[2], box[3] = r0, r1, q0, q1
    return m


@numba.njit(nogil=True, cache=True)
def add_at_shifted(grid, rows, cols, n, dr, dq, value):
    """``grid[rows[i] + dr, cols[i] + dq] += value`` for the first n, in order."""
    for i in range(n):
        grid[rows[i] + dr, cols[i] + dq] += value


@numba.njit(nogil=True, cache=True)
def _bilinear(F, fx0, fy0, inv, wx, wy):
    """Field value and gradient (d/dwx, d/dwy) at a world point; 0 outside."""
    u = (wx - fx0) * inv
    v = (fy0 - wy) * inv
    b0 = int(math.floor(u))
    a0 = int(math.floor(v))
    h, w = F.shape
    if a0 < 0 or b0 < 0 or a0 + 1 >= h or b0 + 1 >= w:
        return 0.0, 0.0, 0.0
    fu = u - b0
    fv = v - a0
    f00 = F[a0, b0]
    f01 = F[a0, b0 + 1]
    f10 = F[a0 + 1, b0]
    f11 = F[a0 + 1, b0 + 1]
    val = (1 - fv) * ((1 - fu) * f00 + fu * f01) + fv * ((1 - fu) * f10 + fu * f11)
    du = (1 - fv) * (f01 - f00) + fv * (f11 - f10)
    dv = (1 - fu) * (f10 - f00) + fu * (f11 - f01)
    return val, du * inv, -dv * inv


@numba.njit(nogil=True, cache=True)
def _score_at(F, A, B, da, db):
    h, w = F.shape
    s = 0.0
    for n in range(A.shape[0]):
        a = A[n] + da
        b = B[n] + db
        if a >= 0 and b >= 0 and a < h and b < w:
            s += F[a, b]
    return s


@numba.njit(nogil=True, cache=True)
def _pen(lam, W, wth, da, db, dth):
    """Prior penalty of an offset (whole cells, radians), per point."""
    return lam * ((da * da + db * db) / (W * W) + dth * dth / (wth * wth))


@numba.njit(nogil=True, cache=True)
def _nearest0(lo, hi):
    """|value| nearest 0 in the whole-number range [lo, hi]."""
    if lo <= 0 <= hi:
        return 0
    return min(abs(lo), abs(hi))


@numba.njit(nogil=True, cache=True, inline="always")
def _max5x5(lo, r, q):
    """The largest of ``lo[r-2:r+3, q-2:q+3]`` (all inside the array)."""
    m = lo[r, q]
    for a in range(r - 2, r + 3):
        la = lo[a]
        m = max(m, max(max(max(la[q - 2], la[q - 1]), max(la[q], la[q + 1])), la[q + 2]))
    return m


@numba.njit(nogil=True, cache=True, inline="always")
def _scatter5(F, kern, a0, b0, wgt):
    """``F[a0-2:a0+3, b0-2:b0+3] += wgt * kern`` for a 5 x 5 kernel (all inside F), cell by cell."""
    for i in range(5):
        Fa = F[a0 - 2 + i]
        ka = kern[i]
        Fa[b0 - 2] += wgt * ka[0]
        Fa[b0 - 1] += wgt * ka[1]
        Fa[b0] += wgt * ka[2]
        Fa[b0 + 1] += wgt * ka[3]
        Fa[b0 + 2] += wgt * ka[4]


@numba.njit(nogil=True, cache=True)
def match_kernel(lo, gx0, gy0, cell, thr, px, py, prior, W, offsets, sigma, k,
                  iters, cq, cm, temp, lam, cap, out):
    n = px.shape[0]
    T = offsets.shape[0]
    inv = 1.0 / cell
    # end points' world positions at each heading (translation = prior's)
    WX = np.empty((T, n))
    WY = np.empty((T, n))
    xmin, xmax, ymin, ymax = 1e300, -1e300, 1e300, -1e300
    for t in range(T):
        th = prior[2] + offsets[t]
        c, s = math.cos(th), math.sin(th)
        for i in range(n):
            wx = prior[0] + c * px[i] - s * py[i]
            wy = prior[1] + s * px[i] + c * py[i]
            WX[t, i] = wx
            WY[t, i] = wy
            xmin = min(xmin, wx)
            xmax = max(xmax, wx)
            ymin = min(ymin, wy)
            ymax = max(ymax, wy)
    K = int(math.ceil(2.0 * sigma * inv))  # cut at 2 sigma, where it has fallen to 0.14
    # the window, a coarse block's overhang (k - 1), the covariance's
    # neighbourhood and room for the refinement's moves: never less than the
    # 4-cell blocks' margin, so the block size changes the speed alone
    pad = W + max(k, 4) + cq + 2
    # the field's box in grid indices: every cell a point can reach, plus the kernel
    gc0 = int(math.floor((xmin - gx0) * inv + 0.5)) - pad
    gc1 = int(math.floor((xmax - gx0) * inv + 0.5)) + pad + 1
    gr0 = int(math.floor((gy0 - ymax) * inv + 0.5)) - pad
    gr1 = int(math.floor((gy0 - ymin) * inv + 0.5)) + pad + 1
    h = gr1 - gr0
    w = gc1 - gc0
    F = np.zeros((h, w))
    # per row of the field, the columns the blur reached: the tables below skip the empty space
    c_lo = np.full(h, w, dtype=np.int64)
    c_hi = np.full(h, -1, dtype=np.int64)
    kern = np.empty((2 * K + 1, 2 * K + 1))
    z = 0.0  # a straight wall one cell thick, fully occupied, reads 1 on its line
    for a in range(-K, K + 1):
        z += math.exp(-a * a * cell * cell / (2.0 * sigma * sigma))
        for b in range(-K, K + 1):
            kern[a + K, b + K] = math.exp(-(a * a + b * b) * cell * cell / (2.0 * sigma * sigma))
    H, Wd = lo.shape
    n_occ = 0
    for r in range(max(gr0 - K, 0), min(gr1 + K, H)):
        lor = lo[r]
        for q in range(max(gc0 - K, 0), min(gc1 + K, Wd)):
            v = lor[q]
            if v > thr:
                n_occ += 1
                # weight: the cell's log-odds against the strongest within two
                # cells, so a band of cells across a wall (a wall on a cell
                # boundary, or the end points' spread) peaks where it is densest
                if r >= 2 and r + 3 <= H and q >= 2 and q + 3 <= Wd:
                    m = _max5x5(lo, r, q)  # away from the grid's edge: no bounds to take
                else:
                    m = v
                    for a in range(max(r - 2, 0), min(r + 3, H)):
                        for b in range(max(q - 2, 0), min(q + 3, Wd)):
                            if lo[a, b] > m:
                                m = lo[a, b]
                wgt = v / m / z
                a0 = r - gr0
                b0 = q - gc0
                for a in range(max(a0 - K, 0), min(a0 + K + 1, h)):
                    c_lo[a] = min(c_lo[a], max(b0 - K, 0))
                    c_hi[a] = max(c_hi[a], min(b0 + K, w - 1))
                if K == 2 and a0 >= 2 and a0 + 3 <= h and b0 >= 2 and b0 + 3 <= w:
                    _scatter5(F, kern, a0, b0, wgt)  # the default blur, inside the box: unrolled
                else:
                    for a in range(max(a0 - K, 0), min(a0 + K + 1, h)):
                        for b in range(max(b0 - K, 0), min(b0 + K + 1, w)):
                            F[a, b] += wgt * kern[a - a0 + K, b - b0 + K]
    fx0 = gx0 + gc0 * cell  # world position of field cell (0, 0)
    fy0 = gy0 - gr0 * cell
    out[_O_OCC] = n_occ
    if cap > 0.0:
        # a surface's ridge no higher than a one-cell line's, however many
        # cells its band of hits spans (see MatcherSettings.field_cap)
        for a in range(h):
            for b in range(w):
                if F[a, b] > cap:
                    F[a, b] = cap
    # coarse table: max over the k x k translations starting at each cell
    # (only where the field is not zero: most of the box is empty space);
    # the field's largest value on the way
    vmax = 1.0  # the refinement's residual is vmax - v, never negative
    Ct = np.zeros((h, w))
    for a in range(h):
        for b in range(c_lo[a], c_hi[a] + 1):
            v = F[a, b]
            if v > 0.0:
                if v > vmax:
                    vmax = v
                for q in range(max(b - k + 1, 0), b + 1):
                    if v > Ct[a, q]:
                        Ct[a, q] = v
    C = np.zeros((h, w))
    for a in range(h):
        for b in range(max(c_lo[a] - k + 1, 0), c_hi[a] + 1):
            v = Ct[a, b]
            if v > 0.0:
                for q in range(max(a - k + 1, 0), a + 1):
                    if v > C[q, b]:
                        C[q, b] = v
    # each point's cell at each heading
    A = np.empty((T, n), dtype=np.int64)
    B = np.empty((T, n), dtype=np.int64)
    for t in range(T):
        for i in range(n):
            A[t, i] = int(math.floor((fy0 - WY[t, i]) * inv + 0.5))
            B[t, i] = int(math.floor((WX[t, i] - fx0) * inv + 0.5))
    nb = (2 * W + 1 + k - 1) // k
    NC = T * nb * nb
    cs = np.empty(NC)
    ct = np.empty(NC, dtype=np.int64)
    ca = np.empty(NC, dtype=np.int64)
    cb = np.empty(NC, dtype=np.int64)
    j = 0
    for t in range(T):
        for ia in range(nb):
            for ib in range(nb):
                da0 = -W + ia * k
                db0 = -W + ib * k
                cs[j] = _score_at(C, A[t], B[t], da0, db0)
                ct[j] = t
                ca[j] = da0
                cb[j] = db0
                j += 1
    # the prior's penalty: the least any pose of a block can pay is taken off its bound
    wth = max(abs(offsets[0]), abs(offsets[T - 1]), 1e-9)
    fn = float(n)
    for jj in range(NC):
        t = ct[jj]
        dmin = _nearest0(ca[jj], min(ca[jj] + k - 1, W))
        emin = _nearest0(cb[jj], min(cb[jj] + k - 1, W))
        cs[jj] -= fn * _pen(lam, W, wth, dmin, emin, offsets[t])
    order = np.argsort(-cs)
    # the prior itself (heading offset 0, no shift, no penalty) is the first
    # bound to beat: blocks that cannot are never opened
    bt, bda, bdb = T // 2, 0, 0
    best_raw = _score_at(F, A[bt], B[bt], 0, 0)
    best = best_raw
    opened = 0
    evals = NC + 1
    for o in range(NC):
        jj = order[o]
        if cs[jj] <= best:
            break
        opened += 1
        t = ct[jj]
        for da in range(ca[jj], min(ca[jj] + k, W + 1)):
            for db in range(cb[jj], min(cb[jj] + k, W + 1)):
                raw = _score_at(F, A[t], B[t], da, db)
                s = raw - fn * _pen(lam, W, wth, da, db, offsets[t])
                evals += 1
                if s > best:
                    best = s
                    best_raw = raw
                    bt, bda, bdb = t, da, db
    out[_O_BLOCKS] = opened
    # does a pose just beyond the window score higher? Then the optimum is outside.
    edge = 0.0
    if abs(bda) == W or abs(bdb) == W:
        for da in range(bda - 1, bda + 2):
            for db in range(bdb - 1, bdb + 2):
                if (abs(da) > W or abs(db) > W) and _score_at(F, A[bt], B[bt], da, db) > best_raw + 1e-9:
                    edge = 1.0
    if T > 1 and (bt == 0 or bt == T - 1):
        # one heading step beyond the window
        step = offsets[1] - offsets[0]
        th = prior[2] + offsets[bt] + (-step if bt == 0 else step)
        c, s = math.cos(th), math.sin(th)
        At = np.empty(n, dtype=np.int64)
        Bt = np.empty(n, dtype=np.int64)
        for i in range(n):
            wx = prior[0] + c * px[i] - s * py[i]
            wy = prior[1] + s * px[i] + c * py[i]
            At[i] = int(math.floor((fy0 - wy) * inv + 0.5))
            Bt[i] = int(math.floor((wx - fx0) * inv + 0.5))
        if _score_at(F, At, Bt, bda, bdb) > best_raw + 1e-9:
            edge = 1.0
    out[_O_EDGE] = edge
    # covariance from the scores around the best pose (Olson's estimate)
    sw = 0.0
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    S = np.zeros((3, 3))
    for t in range(max(bt - cm, 0), min(bt + cm + 1, T)):
        for da in range(bda - cq, bda + cq + 1):
            for db in range(bdb - cq, bdb + cq + 1):
                s = _score_at(F, A[t], B[t], da, db)
                evals += 1
                wgt = math.exp((s - best_raw) / temp)
                x0 = db * cell
                x1 = -da * cell
                x2 = offsets[t]
                sw += wgt
                m0 += wgt * x0
                m1 += wgt * x1
                m2 += wgt * x2
                S[0, 0] += wgt * x0 * x0
                S[0, 1] += wgt * x0 * x1
                S[0, 2] += wgt * x0 * x2
                S[1, 1] += wgt * x1 * x1
                S[1, 2] += wgt * x1 * x2
                S[2, 2] += wgt * x2 * x2
    mu = (m0 / sw, m1 / sw, m2 / sw)
    for a in range(3):
        for b in range(a, 3):
            S[a, b] = S[a, b] / sw - mu[a] * mu[b]
            S[b, a] = S[a, b]
    tstep = offsets[1] - offsets[0] if T > 1 else 0.0
    S[0, 0] += cell * cell / 12.0
    S[1, 1] += cell * cell / 12.0
    S[2, 2] += tstep * tstep / 12.0
    for a in range(3):
        for b in range(3):
            out[_O_COV + 3 * a + b] = S[a, b]
    out[_O_EVALS] = evals
    # Gauss-Newton on the bilinear field, from the best pose of the search,
    # minimising sum (vmax - v)^2 plus the prior's penalty as residuals of its own
    x = prior[0] + bdb * cell
    y = prior[1] - bda * cell
    th = prior[2] + offsets[bt]
    kx = fn * lam / (W * cell) ** 2
    kt = fn * lam / (wth * wth)
    cur, sv = _objective(F, fx0, fy0, inv, px, py, x, y, th, prior, kx, kt, vmax)
    out[_O_RAW] = sv / max(n, 1)
    kept = 0
    for it in range(iters):
        Hm = np.zeros((3, 3))
        g = np.zeros(3)
        c, s = math.cos(th), math.sin(th)
        for i in range(n):
            wx = x + c * px[i] - s * py[i]
            wy = y + s * px[i] + c * py[i]
            v, gx, gy = _bilinear(F, fx0, fy0, inv, wx, wy)
            J = (gx, gy, gx * (-s * px[i] - c * py[i]) + gy * (c * px[i] - s * py[i]))
            r = vmax - v
            for a in range(3):
                g[a] += J[a] * r
                for b in range(3):
                    Hm[a, b] += J[a] * J[b]
        g[0] -= kx * (x - prior[0])
        g[1] -= kx * (y - prior[1])
        g[2] -= kt * (th - prior[2])
        Hm[0, 0] += kx + 1e-9
        Hm[1, 1] += kx + 1e-9
        Hm[2, 2] += kt + 1e-9
        d = _solve3(Hm, g)
        if not (math.isfinite(d[0]) and math.isfinite(d[1]) and math.isfinite(d[2])):
            break
        # a local method: never more than a cell or a heading step per step
        nrm = math.hypot(d[0], d[1])
        if nrm > cell:
            d[0] *= cell / nrm
            d[1] *= cell / nrm
        tl = max(tstep, 0.005)
        if abs(d[2]) > tl:
            d[2] = tl if d[2] > 0 else -tl
        # backtracking: bilinear interpolation is only piecewise smooth
        improved = False
        for half in range(4):
            nx, ny, nt = x + d[0], y + d[1], th + d[2]
            new, nsv = _objective(F, fx0, fy0, inv, px, py, nx, ny, nt, prior, kx, kt, vmax)
            if new < cur:
                improved = True
                break
            d[0] *= 0.5
            d[1] *= 0.5
            d[2] *= 0.5
        if not improved:
            break
        x, y, th, cur, sv = nx, ny, nt, new, nsv
        kept += 1
    out[_O_X] = x
    out[_O_Y] = y
    out[_O_T] = th
    out[_O_SCORE] = sv / max(n, 1)
    out[_O_GN] = kept


@numba.njit(nogil=True, cache=True)
def _objective(F, fx0, fy0, inv, px, py, x, y, th, prior, kx, kt, vmax):
    """(sum (vmax - v)^2 + prior penalty, sum min(v, 1)) at a pose."""
    c, s = math.cos(th), math.sin(th)
    e = 0.0
    sv = 0.0
    for i in range(px.shape[0]):
        v, gx, gy = _bilinear(F, fx0, fy0, inv, x + c * px[i] - s * py[i], y + s * px[i] + c * py[i])
        e += (vmax - v) * (vmax - v)
        sv += min(v, 1.0)
    e += kx * ((x - prior[0]) ** 2 + (y - prior[1]) ** 2) + kt * (th - prior[2]) ** 2
    return e, sv


@numba.njit(nogil=True, cache=True)
def _solve3(Hm, g):
    """H d = g for a symmetric 3 x 3 H, by Cramer's rule (NaN when singular)."""
    det = (Hm[0, 0] * (Hm[1, 1] * Hm[2, 2] - Hm[1, 2] * Hm[2, 1])
           - Hm[0, 1] * (Hm[1, 0] * Hm[2, 2] - Hm[1, 2] * Hm[2, 0])
           + Hm[0, 2] * (Hm[1, 0] * Hm[2, 1] - Hm[1, 1] * Hm[2, 0]))
    d = np.full(3, np.nan)
    if not abs(det) > 1e-30:
        return d
    for a in range(3):
        M = Hm.copy()
        for b in range(3):
            M[b, a] = g[b]
        d[a] = (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
                - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
                + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0])) / det
    return d
