"""Eq. 12 for four beams laid out lane by lane in rows (:func:`eq12_rows`),
for :mod:`.pipelined`: the thread that traces a scan lays its beams out so
that the thread that weighs them reads one stream instead of a row per beam.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from irmap_gui.core.kernels.fastmath import gauss_array


@njit(cache=True, fastmath={"contract"}, nogil=True, error_model="numpy")
def eq12_rows(r_rows, p_rows, row, n4, z4, sigma4, alpha, r_max, g, h, pdet, u, e, bits, out):
    """:func:`.eq12.eq12_ratios` (``accumulate`` False) for four beams laid
    out lane by lane: lane ``l``'s cell ``k`` is row ``row + k``, column
    ``l`` of ``r_rows`` (centre distance);
    its ratio goes to ``out[row + k, l]``. Line for line the arithmetic of
    :func:`.eq12.eq12_ratios`, with the same flags: the same ratios bit for
    bit."""
    nmax = max(max(n4[0], n4[1]), max(n4[2], n4[3]))
    for l in range(4):
        nl = n4[l]
        z = z4[l]
        inv_sigma = 1.0 / sigma4[l] if nl > 0 else 1.0
        for k in range(nmax):
            if k < nl:
                rk = np.uintp(row + k)
                r = r_rows[rk, l]
                d = (r - z) * inv_sigma
                e[k, l] = -0.5 * d * d
                rr = r / r_max
                pd = 1.0 - rr * rr
                pk = p_rows[rk, l]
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
            out[np.uintp(row + j), 0] = ratio
        if j < n4[1]:
            if den1 > 0.0:
                ratio = num1 / den1
            elif num1 > 0.0:
                ratio = math.inf
            else:
                ratio = 1.0
            out[np.uintp(row + j), 1] = ratio
        if j < n4[2]:
            if den2 > 0.0:
                ratio = num2 / den2
            elif num2 > 0.0:
                ratio = math.inf
            else:
                ratio = 1.0
            out[np.uintp(row + j), 2] = ratio
        if j < n4[3]:
            if den3 > 0.0:
                ratio = num3 / den3
            elif num3 > 0.0:
                ratio = math.inf
            else:
                ratio = 1.0
            out[np.uintp(row + j), 3] = ratio
        a0 += g0 * h0 * q0
        q0 *= 1.0 - h0
        a1 += g1 * h1 * q1
        q1 *= 1.0 - h1
        a2 += g2 * h2 * q2
        q2 *= 1.0 - h2
        a3 += g3 * h3 * q3
        q3 *= 1.0 - h3
