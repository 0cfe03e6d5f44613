"""Compiled kernels of the mapper (numba, ``cache=True``).

One kernel maps whole scans: :func:`map_scans`. :class:`irmap_gui.core.mapper.Mapper`
calls it for one scan (``Mapper.step``) and for many (``Mapper.run``, used by
replay and by the benchmark), so what the benchmark times is what maps.
:func:`eq12_ratios` is the O(n) form of the sensor model (eqs. 8-12) that both
the kernel and :func:`irmap_gui.core.sensor_model.ray_likelihood_ratios` use.

Grid coordinates used here: the continuous column coordinate of a world point
is ``u = (x - x0) / cell + 0.5`` and the row coordinate ``v = (y0 - y) / cell + 0.5``,
so cell (row i, col j) covers ``[j, j + 1) x [i, i + 1)`` and its centre is at
``(j + 0.5, i + 0.5)``.

All kernels are exact: no approximation of the model. The one short-cut is to
skip ``exp`` where its argument is below -745.2, where ``exp`` returns 0.0 in
double precision anyway. Eq. 12's Gaussians are computed times ``2^600``, a
factor common to both likelihoods that cancels in the ratio: it is exact
(a power of two) and keeps the terms of a beam far from its reading out of
the subnormal range, where they would lose precision and every operation on
them would cost some hundred cycles.

The arithmetic kernels (:func:`eq12_ratios`, :func:`exp_array`,
:func:`gauss_array`, :func:`log_array`) are compiled with
``fastmath={"contract"}`` and nothing else: ``a * b + c`` may become one
fused multiply-add, rounded once instead of twice. No term is dropped or
reordered; results change by ulps (the exp and log stay within 1 ulp of
libm's).

Compiled with ``error_model="numpy"``: a division needs no zero test (each
division here is guarded or cannot see 0), which changes no result.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

#: Below this argument ``math.exp`` returns exactly 0.0 in float64.
EXP_UNDERFLOW = -745.2

#: A beam's log-ratio is limited to +/- this (only 0 and inf reach it: the log
#: of any positive finite double lies in [-744.5, 709.8]); it keeps the grid
#: finite where the model says "impossible" (a cell at the sensor, alpha = 0).
LOG_RATIO_LIMIT = 745.0

# Beam kinds (int8 codes passed to map_scans).
BEAM_RETURN = 0
BEAM_NO_RETURN = 1
BEAM_SKIP = 2

# Mapping modes.
MODE_BAYES = 0
MODE_DIRECT = 1
MODE_INVERSE = 2


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _safe_log(x):
    if x > 0.0:
        if x < math.inf:
            return math.log(x)
        return LOG_RATIO_LIMIT
    if x == 0.0:
        return -LOG_RATIO_LIMIT
    return 0.0  # NaN: no evidence


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _fold_ratio(li, ratio, product, local):
    """``product[li] *= ratio``, keeping the product in [1e-280, 1e280]: what
    would leave that range (and ratios of 0 or inf) goes into ``local[li]``
    as a log, so the scan's evidence of a cell is ``local + log(product)``
    with one ``log`` per cell instead of one per beam."""
    li = np.uintp(li)  # >= 0: no wraparound
    v = product[li] * ratio
    if v > 1e-280 and v < 1e280:
        product[li] = v
    else:
        local[li] += _safe_log(product[li]) + _safe_log(ratio)
        product[li] = 1.0


@intrinsic
def _pow2(typingctx, k):
    """``2.0 ** k`` for an int64 ``k`` in [-1022, 1023], built from its bits
    (``(k + 1023) << 52``): exact, and unlike a table lookup it vectorises
    without a gather."""
    if not isinstance(k, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        (v,) = args
        v = context.cast(builder, v, signature.args[0], types.int64)
        bits = builder.shl(builder.add(v, ir.Constant(ir.IntType(64), 1023)), ir.Constant(ir.IntType(64), 52))
        return builder.bitcast(bits, ir.DoubleType())

    return types.float64(k), codegen


_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e+00


@njit(cache=True, fastmath={"contract"}, nogil=True, error_model="numpy")
def exp_array(x, n, out, scale_bits):
    """``out[:n] = exp(x[:n])`` for ``x <= 709``, to within 1 ulp of ``math.exp``.

    Cody-Waite reduction ``x = k ln2 + r`` (|r| <= ln2 / 2, ln2 in two parts)
    and the degree-13 Taylor polynomial of ``e^r`` (truncation below 1e-17),
    scaled by ``2^k`` built from its bits. Unlike a call to libm this loop
    vectorises, which makes the Gaussians of eq. 8 about 3x cheaper. Below
    -708 (subnormal results) ``math.exp`` is used, and below -745.2 the
    result is exactly 0.0, as ``math.exp`` gives.

    Parameters
    ----------
    x : (>= n,) float64
    n : int
    out : (>= n,) float64
    scale_bits : (>= n,) int64
        Unused (kept for the signature).
    """
    for i in range(n):
        xi = max(x[i], -708.0)
        k = math.floor(xi * _INV_LN2 + 0.5)
        r = (xi - k * _LN2_HI) - k * _LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        y = p * _pow2(int(k))
        out[i] = y if x[i] > EXP_UNDERFLOW else 0.0
    # only the rare subnormal results take a branch (a select above zeroes
    # the underflowed ones)
    for i in range(n):
        if x[i] < -708.0 and x[i] > EXP_UNDERFLOW:
            out[i] = math.exp(x[i])


# fdlibm's log: log(1 + f) = f - f^2/2 + s (f^2/2 + R(s^2)), s = f / (2 + f)
_LG1 = 6.666666666666735130e-01
_LG2 = 3.999999999940941908e-01
_LG3 = 2.857142874366239149e-01
_LG4 = 2.222219843214978396e-01
_LG5 = 1.818357216161805012e-01
_LG6 = 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01


@njit(cache=True, fastmath={"contract"}, nogil=True, error_model="numpy")
def log_array(x, n, out, bits):
    """``out[:n] = log(x[:n])`` for positive normal finite ``x``, within 1 ulp
    of ``math.log`` (fdlibm's algorithm, error < 1 ulp; glibc's is within
    0.52 ulp, so the two differ by at most 1 ulp, in a few per cent of the
    arguments near 1).

    ``x = 2^k m`` with ``m`` in ``[sqrt(2)/2, sqrt(2))``, split off by integer
    operations on the bits, and the polynomial of fdlibm's ``__ieee754_log``.
    Unlike a call to libm both loops vectorise: about 1.5 ns per argument
    instead of 4.

    Parameters
    ----------
    x : (>= n,) float64
        Arguments: positive, normal, finite (no check).
    n : int
    out : (>= n,) float64
    bits : (>= n,) int64
        Scratch.
    """
    xb = x.view(np.int64)
    mf = bits.view(np.float64)
    for i in range(n):
        ix = xb[i]
        hx = (ix >> 32) + (0x3ff00000 - 0x3fe6a09e)
        out[i] = float((hx >> 20) - 0x3ff)
        bits[i] = (((hx & 0x000fffff) + 0x3fe6a09e) << 32) | (ix & 0xffffffff)
    for i in range(n):
        f = mf[i] - 1.0
        dk = out[i]
        hfsq = 0.5 * f * f
        s = f / (2.0 + f)
        z = s * s
        w = z * z
        t1 = w * (_LG2 + w * (_LG4 + w * _LG6))
        t2 = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
        out[i] = s * (hfsq + (t2 + t1)) + dk * _LN2_LO - hfsq + f + dk * _LN2_HI


#: The Gaussians of eq. 12 are exp(x) 2^GAUSS_SCALE: with x <= 0 and
#: x > -745.2 they lie in [2^-475, 2^601), all normal, and a beam's sums of at
#: most 2^11 terms stay far below overflow.
GAUSS_SCALE = 600


@njit(cache=True, fastmath={"contract"}, nogil=True, error_model="numpy")
def gauss_array(x, n, out):
    """``out[:n] = exp(x[:n]) * 2^GAUSS_SCALE`` for ``x <= 0``, exactly 0 where
    ``x <= EXP_UNDERFLOW`` (where ``math.exp`` itself gives 0).

    :func:`exp_array`'s polynomial with the scale added to the exponent, so
    for ``x >= -708`` it is bit for bit ``exp_array(x) * 2^GAUSS_SCALE``;
    below, where ``exp(x)`` is subnormal, it is within 1 ulp of the scaled
    exact value (where ``exp_array`` keeps only the few bits of a subnormal).

    Parameters
    ----------
    x : (>= n,) float64
        Arguments, ``<= 0`` (``-inf`` allowed: 0).
    n : int
    out : (>= n,) float64
    """
    for i in range(n):
        xi = max(x[i], -746.0)
        k = math.floor(xi * _INV_LN2 + 0.5)
        r = (xi - k * _LN2_HI) - k * _LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        y = p * _pow2(int(k) + GAUSS_SCALE)
        out[i] = y if x[i] > EXP_UNDERFLOW else 0.0


@njit(cache=True, fastmath={"contract"}, nogil=True, error_model="numpy")
def eq12_ratios(beam_r, beam_li, p, b4, n4, z4, sigma4, alpha, r_max, g, h, pdet, u, e, bits, out,
              accumulate, product, local):
    """Likelihood ratios p(z|o_j)/p(z|not o_j) of up to four beams, O(n) per
    beam and without division in the recursions.

    The four beams ("lanes") are interleaved so that their serial recursions
    overlap in the processor; each lane's arithmetic is that of one beam on
    its own. A lane is padded past its last cell with cells that change
    nothing (p_det = 0, g = 0).

    Parameters
    ----------
    beam_r, beam_li : (B, m) float64 / int64
        Centre distances (ascending) and indices into ``p`` of each beam's cells.
    p : float64 array
        Occupancy probabilities before the scan, indexed by ``beam_li``.
    b4 : (4,) int64
        The beams of the four lanes (rows of ``beam_r``).
    n4 : (4,) int64
        Cells per lane (0 = an empty lane).
    z4, sigma4 : (4,) float64
        Readings and their sigma (> 0 where n4 > 0).
    alpha, r_max : float
    g, h, pdet, u, e : (m, 4) float64, bits : (m, 4) int64
        Scratch.
    out : (m, 4) float64
        The ratios (``accumulate`` False).
    accumulate : bool
        Fold each ratio into ``product[beam_li[b, k]]`` instead.
    product, local : float64 arrays

    Notes
    -----
    With ``Q_j = prod_{i<j} (1 - h_i)``, ``A_j = sum_{k<j} g_k h_k Q_k``,
    ``U_n = 0``, ``U_j = g_{j+1} h_{j+1} + (1 - h_{j+1}) U_{j+1}``:
    ``p(z|o_j) = A_j + Q_j (g_j pdet_j + (1 - pdet_j) U_j)`` and ``p(z|not o_j)``
    the same with ``pfal_j``. U is computed backwards first, then Q, A and the
    ratios in one forward pass. The Gaussian's factor ``1 / (sqrt(2 pi) sigma)``
    is common to every term of both and cancels in the ratio, so it is left
    out; the Gaussians are taken times ``2^GAUSS_SCALE`` instead
    (:func:`gauss_array`), an exact scaling of every term that keeps them out
    of the subnormal range. 0/0 (the reading impossible under both hypotheses in double precision)
    gives 1: no evidence.
    """
    nmax = max(max(n4[0], n4[1]), max(n4[2], n4[3]))
    for l in range(4):
        b = b4[l]
        nl = n4[l]
        z = z4[l]
        inv_sigma = 1.0 / sigma4[l] if nl > 0 else 1.0
        for k in range(nmax):
            if k < nl:
                r = beam_r[b, k]
                d = (r - z) * inv_sigma
                e[k, l] = -0.5 * d * d
                rr = r / r_max
                pd = 1.0 - rr * rr
                pk = p[np.uintp(beam_li[b, k])]
                pdet[k, l] = pd
                h[k, l] = pk * pd + (1.0 - pk) * (alpha * pd)
            else:
                # padding that changes nothing: no stop (h = 0), no Gaussian
                e[k, l] = -math.inf
                pdet[k, l] = 0.0
                h[k, l] = 0.0
    gauss_array(e.reshape(-1), nmax * 4, g.reshape(-1))
    u0 = 0.0; u1 = 0.0; u2 = 0.0; u3 = 0.0
    for j in range(nmax - 1, -1, -1):
        u[j, 0] = u0
        u0 = g[j, 0] * h[j, 0] + (1.0 - h[j, 0]) * u0
        u[j, 1] = u1
        u1 = g[j, 1] * h[j, 1] + (1.0 - h[j, 1]) * u1
        u[j, 2] = u2
        u2 = g[j, 2] * h[j, 2] + (1.0 - h[j, 2]) * u2
        u[j, 3] = u3
        u3 = g[j, 3] * h[j, 3] + (1.0 - h[j, 3]) * u3
    q0 = 1.0; q1 = 1.0; q2 = 1.0; q3 = 1.0
    a0 = 0.0; a1 = 0.0; a2 = 0.0; a3 = 0.0
    for j in range(nmax):
        pd0 = pdet[j, 0]
        pf0 = alpha * pd0
        g0 = g[j, 0]
        h0 = h[j, 0]
        w0 = u[j, 0]
        num0 = a0 + q0 * (g0 * pd0 + (1.0 - pd0) * w0)
        den0 = a0 + q0 * (g0 * pf0 + (1.0 - pf0) * w0)
        pd1 = pdet[j, 1]
        pf1 = alpha * pd1
        g1 = g[j, 1]
        h1 = h[j, 1]
        w1 = u[j, 1]
        num1 = a1 + q1 * (g1 * pd1 + (1.0 - pd1) * w1)
        den1 = a1 + q1 * (g1 * pf1 + (1.0 - pf1) * w1)
        pd2 = pdet[j, 2]
        pf2 = alpha * pd2
        g2 = g[j, 2]
        h2 = h[j, 2]
        w2 = u[j, 2]
        num2 = a2 + q2 * (g2 * pd2 + (1.0 - pd2) * w2)
        den2 = a2 + q2 * (g2 * pf2 + (1.0 - pf2) * w2)
        pd3 = pdet[j, 3]
        pf3 = alpha * pd3
        g3 = g[j, 3]
        h3 = h[j, 3]
        w3 = u[j, 3]
        num3 = a3 + q3 * (g3 * pd3 + (1.0 - pd3) * w3)
        den3 = a3 + q3 * (g3 * pf3 + (1.0 - pf3) * w3)
        if j < n4[0]:
            if den0 > 0.0:
                ratio = num0 / den0
            elif num0 > 0.0:
                ratio = math.inf
            else:
                ratio = 1.0
            if accumulate:
                _fold_ratio(beam_li[b4[0], j], ratio, product, local)
            else:
                out[j, 0] = ratio
        if j < n4[1]:
            if den1 > 0.0:
                ratio = num1 / den1
            elif num1 > 0.0:
                ratio = math.inf
            else:
                ratio = 1.0
            if accumulate:
                _fold_ratio(beam_li[b4[1], j], ratio, product, local)
            else:
                out[j, 1] = ratio
        if j < n4[2]:
            if den2 > 0.0:
                ratio = num2 / den2
            elif num2 > 0.0:
                ratio = math.inf
            else:
                ratio = 1.0
            if accumulate:
                _fold_ratio(beam_li[b4[2], j], ratio, product, local)
            else:
                out[j, 2] = ratio
        if j < n4[3]:
            if den3 > 0.0:
                ratio = num3 / den3
            elif num3 > 0.0:
                ratio = math.inf
            else:
                ratio = 1.0
            if accumulate:
                _fold_ratio(beam_li[b4[3], j], ratio, product, local)
            else:
                out[j, 3] = ratio
        a0 += g0 * h0 * q0
        q0 *= 1.0 - h0
        a1 += g1 * h1 * q1
        q1 *= 1.0 - h1
        a2 += g2 * h2 * q2
        q2 *= 1.0 - h2
        a3 += g3 * h3 * q3
        q3 *= 1.0 - h3


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def no_return_ratios(r, p, lis, n, alpha, r_max, out):
    """Ratios for a beam that passed every one of its ``n`` cells.

    The likelihood of passing is ``prod_i (1 - H_i)``; every factor but the
    j-th cancels, leaving ``(1 - pdet_j) / (1 - pfal_j)``, unless another cell
    cannot be passed at all (``h_i = 1``: p = 1 at r = 0), which makes both
    likelihoods 0: ratio 1, no evidence.
    """
    blocked = 0
    for i in range(n):
        rr = r[i] / r_max
        pd = 1.0 - rr * rr
        pi = p[np.uintp(lis[i])]
        if pi * pd + (1.0 - pi) * (alpha * pd) == 1.0:
            blocked += 1
    for j in range(n):
        rr = r[j] / r_max
        pd = 1.0 - rr * rr
        pj = p[np.uintp(lis[j])]
        own = 1 if pj * pd + (1.0 - pj) * (alpha * pd) == 1.0 else 0
        if blocked - own > 0:
            out[j] = 1.0
        else:
            out[j] = (1.0 - pd) / (1.0 - alpha * pd)


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _dda_start(u0, v0, du, dv, cell):
    """The start of the cell traversal (Amanatides and Woo) of :func:`trace_beam`
    and :func:`_trace_file`: the start cell, and per axis the step, the ray
    length to the first crossing and between crossings (cm)."""
    col = int(math.floor(u0))
    row = int(math.floor(v0))
    inf = math.inf
    if du > 0.0:
        step_c = 1
        t_max_c = (col + 1.0 - u0) / du * cell
        t_delta_c = cell / du
    elif du < 0.0:
        step_c = -1
        t_max_c = (u0 - col) / (-du) * cell
        t_delta_c = cell / (-du)
    else:
        step_c = 0
        t_max_c = inf
        t_delta_c = inf
    if dv > 0.0:
        step_r = 1
        t_max_r = (row + 1.0 - v0) / dv * cell
        t_delta_r = cell / dv
    elif dv < 0.0:
        step_r = -1
        t_max_r = (v0 - row) / (-dv) * cell
        t_delta_r = cell / (-dv)
    else:
        step_r = 0
        t_max_r = inf
        t_delta_r = inf
    return col, row, step_c, t_max_c, t_delta_c, step_r, t_max_r, t_delta_r


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def trace_beam(u0, v0, du, dv, t_end, cell, r_max, row_lo, row_hi, col_lo, col_hi, rows, cols, rs):
    """Cells that the beam's line passes through from the sensor to ``t_end`` cm
    (Amanatides-Woo), keeping those whose centre lies closer than ``r_max``.

    Parameters
    ----------
    u0, v0 : float
        Sensor position in continuous (column, row) grid coordinates.
    du, dv : float
        Unit direction of the beam in the same coordinates (dv = -sin).
    t_end : float
        Length of the beam's segment (cm); a cell is crossed when the segment
        enters it at a distance <= t_end.
    cell, r_max : float
        Cell size (cm) and maximum range (cm).
    row_lo, row_hi, col_lo, col_hi : int
        Half-open bounds of the grid in these coordinates; cells outside are
        not reported (the caller makes sure that every cell within ``r_max``
        lies inside).
    rows, cols : (m,) int64, rs : (m,) float64
        Receive the cells in traversal order with their centre distance (cm).

    Returns
    -------
    n : int
        Number of cells written.
    """
    col, row, step_c, t_max_c, t_delta_c, step_r, t_max_r, t_delta_r = _dda_start(u0, v0, du, dv, cell)
    n = 0
    m = rows.shape[0]
    # the bounds as one unsigned comparison each, the two ends of the
    # segment as one
    n_row = np.uint64(row_hi - row_lo) if row_hi > row_lo else np.uint64(0)
    n_col = np.uint64(col_hi - col_lo) if col_hi > col_lo else np.uint64(0)
    t_stop = min(t_end, r_max + cell)
    while True:
        dx = col + 0.5 - u0
        dy = row + 0.5 - v0
        rc = math.sqrt(dx * dx + dy * dy) * cell
        if rc < r_max and np.uint64(row - row_lo) < n_row and np.uint64(col - col_lo) < n_col and n < m:
            un = np.uintp(n)
            rows[un] = row
            cols[un] = col
            rs[un] = rc
            n += 1
        if t_max_c < t_max_r:
            t = t_max_c
            col += step_c
            t_max_c += t_delta_c
        else:
            t = t_max_r
            row += step_r
            t_max_r += t_delta_r
        if t > t_stop:
            break
    return n


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _sort_by_distance(rows, cols, rs, n):
    """Stable insertion sort by centre distance (the traversal order is
    nearly sorted, so this costs little); ties keep traversal order.

    A beam's traversal order is as a rule already sorted: one branch-free
    pass (which vectorises) checks it and skips the sort, whose result would
    be the same order."""
    unsorted = False
    for i in range(1, n):
        unsorted |= rs[i - 1] > rs[i]
    if not unsorted:
        return
    for i in range(1, n):
        ri = rs[i]
        ro = rows[i]
        co = cols[i]
        j = i - 1
        while j >= 0 and rs[j] > ri:
            rs[j + 1] = rs[j]
            rows[j + 1] = rows[j]
            cols[j + 1] = cols[j]
            j -= 1
        rs[j + 1] = ri
        rows[j + 1] = ro
        cols[j + 1] = co


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _trace_file(u0, v0, du, dv, t_end, cell, r_max, row_lo, row_hi, col_lo, col_hi,
                wr0, wc0, wsize, ncols, b, beam_li, beam_r, touched, touched_list, touched_g,
                nt, counts_flat):
    """:func:`trace_beam` and the filing of each cell fused in one pass
    (MODE_BAYES): the same cells, in the same order, with the same distances,
    written straight into row ``b`` of ``beam_li`` (window index) and
    ``beam_r``; each cell is listed in the scan's touched list (window index
    in ``touched_list``, flat grid index in ``touched_g``) when new, and its
    ``counts`` incremented. The window and grid indices are stepped with the
    traversal instead of computed from (row, col).

    Returns ``(n, nt, row0, col0, row1, col1, unsorted)``: the cells written,
    the new length of the touched list, the (reference-lattice) row and
    column of the first and the last cell written (rows and columns are
    monotone along a beam, so their box holds every cell of it), and whether
    a cell came closer than the one before it (then the row needs
    :func:`_sort_row_by_distance`; as a rule it does not).
    """
    col, row, step_c, t_max_c, t_delta_c, step_r, t_max_r, t_delta_r = _dda_start(u0, v0, du, dv, cell)
    n = 0
    m = beam_li.shape[1]
    n_row = np.uint64(row_hi - row_lo) if row_hi > row_lo else np.uint64(0)
    n_col = np.uint64(col_hi - col_lo) if col_hi > col_lo else np.uint64(0)
    t_stop = min(t_end, r_max + cell)
    # window index and flat grid index of (row, col), stepped with it
    li = (row - wr0) * wsize + (col - wc0)
    gi = (row - row_lo) * ncols + (col - col_lo)
    dli_r = step_r * wsize
    dgi_r = step_r * ncols
    row0 = row
    col0 = col
    row1 = row
    col1 = col
    r_prev = 0.0
    unsorted = False
    while True:
        dx = col + 0.5 - u0
        dy = row + 0.5 - v0
        rc = math.sqrt(dx * dx + dy * dy) * cell
        if rc < r_max and np.uint64(row - row_lo) < n_row and np.uint64(col - col_lo) < n_col and n < m:
            if n == 0:
                row0 = row
                col0 = col
            row1 = row
            col1 = col
            un = np.uintp(n)
            beam_li[b, un] = li
            beam_r[b, un] = rc
            # the check that the cells come in order of distance, on the way
            unsorted |= rc < r_prev
            r_prev = rc
            uli = np.uintp(li)
            unt = np.uintp(nt)
            fresh = 1 - touched[uli]
            touched[uli] = 1
            touched_list[unt] = li
            touched_g[unt] = gi
            nt += fresh
            ugi = np.uintp(gi)
            c = counts_flat[ugi]
            if c < 4294967295:
                counts_flat[ugi] = c + 1
            n += 1
        if t_max_c < t_max_r:
            t = t_max_c
            col += step_c
            li += step_c
            gi += step_c
            t_max_c += t_delta_c
        else:
            t = t_max_r
            row += step_r
            li += dli_r
            gi += dgi_r
            t_max_r += t_delta_r
        if t > t_stop:
            break
    return n, nt, row0, col0, row1, col1, unsorted


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _sort_row_by_distance(li, rs, n):
    """:func:`_sort_by_distance` of one beam's row of ``beam_li`` and
    ``beam_r`` (the caller has checked that it is needed): the same stable
    order."""
    for i in range(1, n):
        ri = rs[i]
        lo = li[i]
        j = i - 1
        while j >= 0 and rs[j] > ri:
            rs[j + 1] = rs[j]
            li[j + 1] = li[j]
            j -= 1
        rs[j + 1] = ri
        li[j + 1] = lo


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def sensor_poses(poses, mount_x, mount_y, out):
    """World position and heading of the sensor for robot poses.

    Parameters
    ----------
    poses : (N, 3) float64
        Robot poses (x_cm, y_cm, theta_rad).
    mount_x, mount_y : float
        Sensor position in the robot frame (cm).
    out : (4, N) float64
        Out: sensor x, y (cm) and the cos and sin of the robot's heading
        (the mount's own angle is in the beam directions). One function for
        every caller, so the window and the kernel agree to the bit.
    """
    for i in range(poses.shape[0]):
        t = poses[i, 2]
        c = math.cos(t)
        s = math.sin(t)
        out[0, i] = poses[i, 0] + c * mount_x - s * mount_y
        out[1, i] = poses[i, 1] + s * mount_x + c * mount_y
        out[2, i] = c
        out[3, i] = s


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def nn_correct_cm(raw_cm, w1, b1, w2, b2, w3, b3, out):
    """Eq. 2 network applied to readings in cm (metres inside), elementwise,
    in a fixed order of operations so the result of a reading does not depend
    on how many are corrected together."""
    for i in range(raw_cm.shape[0]):
        x = raw_cm[i] / 100.0
        s0 = b2[0]
        s1 = b2[1]
        for k in range(6):
            t = math.tanh(w1[k] * x + b1[k])
            s0 += w2[0, k] * t
            s1 += w2[1, k] * t
        out[i] = (w3[0] * math.tanh(s0) + w3[1] * math.tanh(s1) + b3) * 100.0


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def classify_readings(raw, use_nn, table, w1, b1, w2, b2, w3, b3, r_max, corrected, kind):
    """Correct raw readings (cm) and class each beam.

    A reading is corrected by the eq. 2 network (``use_nn``) or taken as is.
    Readings that are whole millimetres (all readings from the wire) are
    looked up in ``table`` (``table[k]`` = the network at ``k / 10`` cm,
    computed by :func:`nn_correct_cm`, so the lookup gives the same bits).

    Parameters
    ----------
    raw : (m,) float64
        Raw readings (cm); NaN = no return.
    use_nn : bool
    table : (t,) float64
    w1, b1, w2, b2, w3, b3 :
        Network weights (see :func:`nn_correct_cm`).
    r_max : float
    corrected : (m,) float64
        Out: corrected reading, NaN for NaN or invalid readings.
    kind : (m,) int8
        Out: BEAM_RETURN (0 < corrected < r_max), BEAM_NO_RETURN (NaN, or
        corrected >= r_max) or BEAM_SKIP (invalid: <= 0, inf, > 2 r_max, or a
        correction that is not a positive number).
    """
    one = np.empty(1)
    res = np.empty(1)
    nt = table.shape[0]
    for i in range(raw.shape[0]):
        x = raw[i]
        if math.isnan(x):
            corrected[i] = math.nan
            kind[i] = BEAM_NO_RETURN
            continue
        if not (x > 0.0 and x <= 2.0 * r_max):
            corrected[i] = math.nan
            kind[i] = BEAM_SKIP
            continue
        if use_nn:
            k = int(math.floor(x * 10.0 + 0.5))
            if k < nt and k / 10.0 == x:
                y = table[k]
            else:
                one[0] = x
                nn_correct_cm(one, w1, b1, w2, b2, w3, b3, res)
                y = res[0]
        else:
            y = x
        if math.isfinite(y) and y > 0.0:
            corrected[i] = y
            kind[i] = BEAM_RETURN if y < r_max else BEAM_NO_RETURN
        else:
            corrected[i] = math.nan
            kind[i] = BEAM_SKIP


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def map_scans(log_odds, counts, cell, ref_x, ref_y, d_row, d_col,
              sensor_x, sensor_y, sensor_cos, sensor_sin, active,
              beam_cos, beam_sin, z_cm, kind,
              sig_a, sig_b, sig_c, alpha, r_max, lo, hi, half, mode,
              hit_lo, miss_lo,
              local, touched, touched_list, touched_row, touched_col, p_cache, product,
              tmp_e, tmp_g, tmp_bits, beam_n, beam_li, beam_r, state, region_out):
    """Map scans into the grid (in place): the whole mapping step.

    Parameters
    ----------
    log_odds : (H, W) float64, counts : (H, W) uint32
        The global grid, changed in place.
    cell, ref_x, ref_y : float
        Cell size and the reference lattice: the world position of the centre
        of the mapper's initial cell (0, 0). Beams are traced in this lattice,
        whatever the grid's growth, so the map does not depend on when and
        how the grid grew.
    d_row, d_col : int
        Grid index of the reference cell (0, 0): rows and columns added above
        and to the left by growth.
    sensor_x, sensor_y, sensor_cos, sensor_sin : (N,) float64
        Sensor pose of each scan in the world (cm; cos and sin of its heading).
    active : (N,) bool
        Scans to map (False: skipped, e.g. a bad pose).
    beam_cos, beam_sin : (B,) float64
        Beam directions in the sensor frame.
    z_cm : (N, B) float64
        Corrected readings (cm), used where ``kind == BEAM_RETURN``.
    kind : (N, B) int8
        BEAM_RETURN, BEAM_NO_RETURN or BEAM_SKIP.
    sig_a, sig_b, sig_c : float
        Eq. 1 coefficients.
    alpha, r_max : float
    lo, hi : float
        Log-odds clamp.
    half : int
        Half-size of the local window (cells); the window is
        ``(2 half + 1)^2`` around the cell containing the sensor and must
        lie inside the grid.
    mode : int
        MODE_BAYES, MODE_DIRECT or MODE_INVERSE.
    hit_lo, miss_lo : float
        Log-odds of a hit and a miss (MODE_INVERSE).
    local : ((2 half + 1)^2,) float64, touched : same shape, uint8
        The local map, window-indexed; all zero where ``touched`` is unset.
        On return they hold the last mapped scan's local map: its evidence
        in log-odds (MODE_BAYES), or 1 = miss / 2 = hit.
    touched_list, touched_row, touched_col : ((2 half + 1)^2 + 1,) int64
        Window index and grid (row, col) of the touched cells of the last scan
        (MODE_BAYES: ``touched_row`` holds the flat grid index
        ``row * W + col`` instead, and ``touched_col`` is unused).
    p_cache, product : ((2 half + 1)^2,) float64
        Scratch: p(o) of each touched cell before the scan (computed once
        per cell and scan, after every beam has been traced), and the running
        product of its beams' ratios (folded into ``local`` before it could
        leave [1e-280, 1e280]), so there is one ``log`` per cell, not per beam.
    tmp_e, tmp_g : ((2 half + 1)^2,) float64, tmp_bits : same, int64
        Scratch of the p(o) pass.
    beam_n : (B,) int64, beam_li : (B, m) int64, beam_r : (B, m) float64
        Scratch: each beam's cells (window index, centre distance), with
        ``m >= 2 r_max / cell + 8``.
    state : (8,) int64
        In/out: [0] number of touched cells of the last scan, [1], [2] window
        origin (row, col) of the last scan. Out: [6] scans mapped.
    region_out : (4,) int64
        Out: bounding box (row0, row1, col0, col1), half-open, of the cells
        changed by all the scans; (0, 0, 0, 0) when none.
    """
    nrows, ncols = log_odds.shape
    wsize = 2 * half + 1
    nscan, nbeam = z_cm.shape
    m = int(2.0 * r_max / cell) + 8
    rows = np.empty(m, np.int64)
    cols = np.empty(m, np.int64)
    rs = np.empty(m, np.float64)
    ratio = np.empty(m, np.float64)
    order = np.empty(nbeam, np.int64)
    order_in = np.empty(nbeam, np.int64)
    n_count = np.empty(m + 1, np.int64)
    b4 = np.empty(4, np.int64)
    n4 = np.empty(4, np.int64)
    z4 = np.empty(4, np.float64)
    sig4 = np.empty(4, np.float64)
    g4 = np.empty((m, 4), np.float64)
    h4 = np.empty((m, 4), np.float64)
    pd4 = np.empty((m, 4), np.float64)
    u4 = np.empty((m, 4), np.float64)
    e4 = np.empty((m, 4), np.float64)
    out4 = np.empty((m, 4), np.float64)
    bits4 = np.empty((m, 4), np.int64)
    inv_cell = 1.0 / cell
    rr0 = nrows
    rr1 = -1
    cc0 = ncols
    cc1 = -1
    n_scans = 0
    bayes = mode == MODE_BAYES
    lo_flat = log_odds.reshape(-1)
    counts_flat = counts.reshape(-1)
    last = -1
    for s in range(nscan):
        if active[s]:
            last = s
    for s in range(nscan):
        if not active[s]:
            continue
        # clear the previous scan's local map (only what it touched)
        nt = state[0]
        for t in range(nt):
            li = np.uintp(touched_list[t])
            local[li] = 0.0
            touched[li] = 0
        nt = 0
        u0 = (sensor_x[s] - ref_x) * inv_cell + 0.5
        v0 = (ref_y - sensor_y[s]) * inv_cell + 0.5
        wr0 = int(math.floor(v0)) - half
        wc0 = int(math.floor(u0)) - half
        state[1] = wr0 + d_row
        state[2] = wc0 + d_col
        cs = sensor_cos[s]
        sn = sensor_sin[s]
        for b in range(nbeam):
            beam_n[b] = 0
            kb = kind[s, b]
            if kb == BEAM_SKIP or (kb == BEAM_NO_RETURN and mode == MODE_DIRECT):
                continue
            # world direction = sensor heading rotated by the beam angle
            wx = cs * beam_cos[b] - sn * beam_sin[b]
            wy = sn * beam_cos[b] + cs * beam_sin[b]
            z = z_cm[s, b]
            if kb == BEAM_RETURN:
                sigma = (sig_a * z + sig_b) * z + sig_c
                t_end = z + 2.0 * sigma if bayes else z
                if t_end > r_max:
                    t_end = r_max
            else:
                sigma = 1.0
                t_end = r_max
            if bayes:
                # traced and filed in one pass; touched_row holds the flat
                # grid index of each listed cell
                n, nt, i0, j0, i1, j1, unsorted = _trace_file(
                    u0, v0, wx, -wy, t_end, cell, r_max, -d_row, nrows - d_row,
                    -d_col, ncols - d_col, wr0, wc0, wsize, ncols, b, beam_li, beam_r,
                    touched, touched_list, touched_row, nt, counts_flat)
                if n == 0:
                    continue
                for i in (i0 + d_row, i1 + d_row):
                    if i < rr0:
                        rr0 = i
                    if i > rr1:
                        rr1 = i
                for j in (j0 + d_col, j1 + d_col):
                    if j < cc0:
                        cc0 = j
                    if j > cc1:
                        cc1 = j
                if unsorted:
                    _sort_row_by_distance(beam_li[b], beam_r[b], n)
                beam_n[b] = n
                continue
            n = trace_beam(u0, v0, wx, -wy, t_end, cell, r_max, -d_row, nrows - d_row,
                           -d_col, ncols - d_col, rows, cols, rs)
            if n == 0:
                continue
            # rows and columns are monotone along a beam: its cells lie in the
            # box of the first and last in traversal order (before sorting)
            for k in (0, n - 1):
                i = rows[k] + d_row
                j = cols[k] + d_col
                if i < rr0:
                    rr0 = i
                if i > rr1:
                    rr1 = i
                if j < cc0:
                    cc0 = j
                if j > cc1:
                    cc1 = j
            # window index of each cell; the scan's touched cells listed once
            # (without a branch: the list slot is written, and kept if new)
            end_row = -1
            end_col = -1
            if kb == BEAM_RETURN and not bayes:
                # the cell containing the reading's end point (a hit)
                end_col = int(math.floor(u0 + wx * z * inv_cell))
                end_row = int(math.floor(v0 - wy * z * inv_cell))
            for k in range(n):
                li = (rows[k] - wr0) * wsize + (cols[k] - wc0)
                i = rows[k] + d_row
                j = cols[k] + d_col
                beam_li[b, k] = li
                beam_r[b, k] = rs[k]
                # indices >= 0 by construction: as unsigned, numba adds no
                # negative-index wraparound to each access
                uli = np.uintp(li)
                unt = np.uintp(nt)
                ui = np.uintp(i)
                uj = np.uintp(j)
                fresh = 1 - touched[uli]
                touched[uli] = 1
                touched_list[unt] = li
                touched_row[unt] = i
                touched_col[unt] = j
                nt += fresh
                c = counts[ui, uj]
                if c < 4294967295:
                    counts[ui, uj] = c + 1
                if not bayes:
                    # 1 = free, 2 = occupied; occupied wins within a scan
                    v = 1.0
                    if k == n - 1 and end_row == rows[k] and end_col == cols[k]:
                        v = 2.0
                    if v > local[li]:
                        local[li] = v
            beam_n[b] = n
        if bayes:
            # p(o) of every touched cell from the map before the scan, once
            for t in range(nt):
                tmp_e[t] = -lo_flat[np.uintp(touched_row[t])]
            exp_array(tmp_e, nt, tmp_g, tmp_bits)
            for t in range(nt):
                li = np.uintp(touched_list[t])
                p_cache[li] = 1.0 / (1.0 + tmp_g[t])
                product[li] = 1.0
            # returns four at a time, grouped by length so the lanes are alike
            nret = 0
            n_top = 0
            for b in range(nbeam):
                n = beam_n[b]
                if n == 0:
                    continue
                if kind[s, b] == BEAM_RETURN:
                    order_in[nret] = b
                    nret += 1
                    n_top = max(n_top, n)
                else:
                    b_li = beam_li[b]
                    no_return_ratios(beam_r[b], p_cache, b_li, n, alpha, r_max, ratio)
                    for k in range(n):
                        _fold_ratio(b_li[k], ratio[k], product, local)
            # stable counting sort by cell count (beam order within a count)
            for v in range(n_top + 1):
                n_count[v] = 0
            for i in range(nret):
                n_count[beam_n[order_in[i]]] += 1
            start = 0
            for v in range(n_top + 1):
                c = n_count[v]
                n_count[v] = start
                start += c
            for i in range(nret):
                b = order_in[i]
                v = beam_n[b]
                order[n_count[v]] = b
                n_count[v] += 1
            for grp in range(0, nret, 4):
                for l in range(4):
                    if grp + l < nret:
                        b = order[grp + l]
                        z = z_cm[s, b]
                        b4[l] = b
                        n4[l] = beam_n[b]
                        z4[l] = z
                        sig4[l] = (sig_a * z + sig_b) * z + sig_c
                    else:
                        b4[l] = order[grp]
                        n4[l] = 0
                        z4[l] = 1.0
                        sig4[l] = 1.0
                eq12_ratios(beam_r, beam_li, p_cache, b4, n4, z4, sig4, alpha, r_max,
                          g4, h4, pd4, u4, e4, bits4, out4, True, product, local)
        if bayes:
            # the log of each cell's product (in [1e-280, 1e280]), vectorised
            for t in range(nt):
                tmp_e[t] = product[np.uintp(touched_list[t])]
            log_array(tmp_e, nt, tmp_g, tmp_bits)
        # eq. 7: add the local map to the global one, clamp
        if bayes:
            if s == last:
                # the last scan's local map stays for the caller
                for t in range(nt):
                    li = np.uintp(touched_list[t])
                    gi = np.uintp(touched_row[t])
                    ev = local[li] + tmp_g[t]
                    local[li] = ev
                    lo_flat[gi] = min(max(lo_flat[gi] + ev, lo), hi)
                state[0] = nt
            else:
                # the others' are cleared on the way (nothing left to clear)
                for t in range(nt):
                    li = np.uintp(touched_list[t])
                    gi = np.uintp(touched_row[t])
                    ev = local[li] + tmp_g[t]
                    local[li] = 0.0
                    touched[li] = 0
                    lo_flat[gi] = min(max(lo_flat[gi] + ev, lo), hi)
                state[0] = 0
            n_scans += 1
            continue
        for t in range(nt):
            li = np.uintp(touched_list[t])
            i = np.uintp(touched_row[t])
            j = np.uintp(touched_col[t])
            if mode == MODE_INVERSE:
                if local[li] == 2.0:
                    x = log_odds[i, j] + hit_lo
                else:
                    x = log_odds[i, j] + miss_lo
            else:
                # direct: every reading is plotted and stays plotted; a crossing
                # beam frees only cells no reading has marked
                if local[li] == 2.0 or log_odds[i, j] >= hi:
                    x = hi
                else:
                    x = lo
            log_odds[i, j] = min(max(x, lo), hi)
        state[0] = nt
        n_scans += 1
    state[6] = n_scans
    if rr1 >= rr0:
        region_out[0] = rr0
        region_out[1] = rr1 + 1
        region_out[2] = cc0
        region_out[3] = cc1 + 1
    else:
        region_out[0] = 0
        region_out[1] = 0
        region_out[2] = 0
        region_out[3] = 0


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def observed_box(log_odds, counts, out):
    """Bounding box of the cells that differ from an empty grid.

    A cell differs when it was observed (count > 0) or its log-odds is not 0.
    ``out`` receives ``(row0, row1, col0, col1)``, half-open; all zeros when
    every cell is as in an empty grid.
    """
    H, W = log_odds.shape
    r0 = H
    r1 = -1
    c0 = W
    c1 = -1
    for i in range(H):
        first = -1
        last = -1
        for j in range(W):
            if counts[i, j] != 0 or log_odds[i, j] != 0.0:
                first = j
                break
        if first < 0:
            continue
        for j in range(W - 1, first - 1, -1):
            if counts[i, j] != 0 or log_odds[i, j] != 0.0:
                last = j
                break
        if i < r0:
            r0 = i
        r1 = i
        if first < c0:
            c0 = first
        if last > c1:
            c1 = last
    if r1 < 0:
        out[0] = 0
        out[1] = 0
        out[2] = 0
        out[3] = 0
    else:
        out[0] = r0
        out[1] = r1 + 1
        out[2] = c0
        out[3] = c1 + 1
