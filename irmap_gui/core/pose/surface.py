"""Surfaces as local lines: per-cell moments of the end points, and a point-to-line refinement on them.

The correlative matcher scores a pose by a blurred count of the hits
(:class:`~irmap_gui.core.pose.matcher.HitMap`). Counting has two costs that
no choice of blur removes (docs/pose.md, *Point-to-line refinement*): the
points are drawn to cell centres, and a surface seen by many scans reads
higher than one seen by few, so a return near the edge of what is mapped is
pulled towards the better-mapped side, and along a corridor the pull decides
the match. Here each cell keeps the weighted moments of the end points that
fell in it (weight, first and second moments, the weight 1/σ(d)² of the
sensor's eq. 1), so that a patch of cells around any point gives the mean
and the covariance of the surface there: a local line, wherever the points
lie inside their cells, whatever number of scans saw it.

:func:`refine` then minimises, by Gauss-Newton, the sum of the returns'
squared distances to their patches' lines, each divided by its variance (the
return's σ(d)² and the line's own uncertainty), with a Huber kernel, plus
the prior's Mahalanobis distance (the prediction and its covariance): a
maximum a posteriori pose. Along a direction the lines do not fix (a
corridor) the prior decides; across it the returns do, and the Hessian's
inverse is the pose's covariance. Returns whose patch holds too few points,
or no line (a corner, scattered clutter), are left out: they neither pull
nor push. This is the point-to-line metric of ICP (Censi's PLICP, the
normal-distributions transform's local Gaussians) on our own grid: no kept
library keeps such moments incrementally for a map that grows every scan.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from irmap_gui.core.pose import se2

#: Outputs of :func:`_refine_kernel`: x, y, theta, then the 3 x 3 Hessian, then returns used, iterations.
_R_N = 14


@njit(cache=True, nogil=True)
def _add_kernel(m, x0, y0, cell, px, py, w):
    H, W = m.shape[1], m.shape[2]
    for i in range(px.shape[0]):
        q = int(math.floor((px[i] - x0) / cell))
        r = int(math.floor((py[i] - y0) / cell))
        if r < 0 or r >= H or q < 0 or q >= W:
            continue
        dx = px[i] - (x0 + (q + 0.5) * cell)
        dy = py[i] - (y0 + (r + 0.5) * cell)
        wi = w[i]
        m[0, r, q] += wi
        m[1, r, q] += wi * dx
        m[2, r, q] += wi * dy
        m[3, r, q] += wi * dx * dx
        m[4, r, q] += wi * dx * dy
        m[5, r, q] += wi * dy * dy
        m[6, r, q] += 1.0


@njit(cache=True, nogil=True)
def _patch(m, r0, q0, half, cell, out):
    """Mean (relative to cell (r0, q0)'s centre), normal and variances of the patch around a cell; False if none."""
    H, W = m.shape[1], m.shape[2]
    sw = 0.0
    sx = 0.0
    sy = 0.0
    sxx = 0.0
    sxy = 0.0
    syy = 0.0
    cnt = 0.0
    for r in range(max(r0 - half, 0), min(r0 + half + 1, H)):
        oy = (r - r0) * cell
        for q in range(max(q0 - half, 0), min(q0 + half + 1, W)):
            w = m[0, r, q]
            if w <= 0.0:
                continue
            ox = (q - q0) * cell
            mx = m[1, r, q]
            my = m[2, r, q]
            sw += w
            sx += mx + w * ox
            sy += my + w * oy
            sxx += m[3, r, q] + 2.0 * ox * mx + w * ox * ox
            sxy += m[4, r, q] + ox * my + oy * mx + w * ox * oy
            syy += m[5, r, q] + 2.0 * oy * my + w * oy * oy
            cnt += m[6, r, q]
    if sw <= 0.0:
        return False
    ax = sx / sw
    ay = sy / sw
    cxx = sxx / sw - ax * ax
    cxy = sxy / sw - ax * ay
    cyy = syy / sw - ay * ay
    mean = 0.5 * (cxx + cyy)
    rad = math.sqrt(max(0.25 * (cxx - cyy) ** 2 + cxy * cxy, 0.0))
    lmax = mean + rad
    lmin = max(mean - rad, 0.0)
    ang = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)
    out[0] = ax
    out[1] = ay
    out[2] = -math.sin(ang)
    out[3] = math.cos(ang)
    out[4] = lmin
    out[5] = lmax
    out[6] = cnt
    return True


@njit(cache=True, nogil=True)
def _refine_kernel(m, x0, y0, cell, px, py, sig2, init, prior, prior_info, iters, half, min_count,
                   max_ratio, huber, out):
    H, W = m.shape[1], m.shape[2]
    x = init[0]
    y = init[1]
    t = init[2]
    patch = np.empty(7)
    Hm = np.zeros((3, 3))
    g = np.zeros(3)
    used = 0
    it = 0
    for it in range(iters):
        c = math.cos(t)
        s = math.sin(t)
        for a in range(3):
            g[a] = 0.0
            for b in range(3):
                Hm[a, b] = prior_info[a, b]
        e0 = x - prior[0]
        e1 = y - prior[1]
        e2 = t - prior[2]
        e2 = (e2 + math.pi) % (2.0 * math.pi) - math.pi
        for a in range(3):
            g[a] = prior_info[a, 0] * e0 + prior_info[a, 1] * e1 + prior_info[a, 2] * e2
        used = 0
        for i in range(px.shape[0]):
            wx = x + c * px[i] - s * py[i]
            wy = y + s * px[i] + c * py[i]
            q = int(math.floor((wx - x0) / cell))
            r = int(math.floor((wy - y0) / cell))
            if r < 0 or r >= H or q < 0 or q >= W:
                continue
            if not _patch(m, r, q, half, cell, patch):
                continue
            if patch[6] < min_count or patch[4] > max_ratio * patch[5]:
                continue
            cx = x0 + (q + 0.5) * cell + patch[0]
            cy = y0 + (r + 0.5) * cell + patch[1]
            nx = patch[2]
            ny = patch[3]
            res = nx * (wx - cx) + ny * (wy - cy)
            var = sig2[i] + patch[4] / patch[6]
            w = 1.0 / var
            z = abs(res) * math.sqrt(w)
            if z > huber:
                w *= huber / z
            j0 = nx
            j1 = ny
            j2 = nx * (-(wy - y)) + ny * (wx - x)
            J = (j0, j1, j2)
            for a in range(3):
                g[a] += w * J[a] * res
                for b in range(3):
                    Hm[a, b] += w * J[a] * J[b]
            used += 1
        if used < 3:
            break
        # 3 x 3 solve by Cramer's rule (the Hessian is positive definite with the prior)
        a00, a01, a02 = Hm[0, 0], Hm[0, 1], Hm[0, 2]
        a11, a12, a22 = Hm[1, 1], Hm[1, 2], Hm[2, 2]
        det = (a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02))
        if not det > 0.0:
            break
        i00 = (a11 * a22 - a12 * a12) / det
        i01 = (a02 * a12 - a01 * a22) / det
        i02 = (a01 * a12 - a02 * a11) / det
        i11 = (a00 * a22 - a02 * a02) / det
        i12 = (a01 * a02 - a00 * a12) / det
        i22 = (a00 * a11 - a01 * a01) / det
        d0 = -(i00 * g[0] + i01 * g[1] + i02 * g[2])
        d1 = -(i01 * g[0] + i11 * g[1] + i12 * g[2])
        d2 = -(i02 * g[0] + i12 * g[1] + i22 * g[2])
        x += d0
        y += d1
        t += d2
        if abs(d0) < 1e-3 and abs(d1) < 1e-3 and abs(d2) < 1e-5:
            break
    out[0] = x
    out[1] = y
    out[2] = t
    for a in range(3):
        for b in range(3):
            out[3 + 3 * a + b] = Hm[a, b]
    out[12] = used
    out[13] = it + 1


#: Smallest standard deviation (cm) a return is weighted with: the sensor's eq. 1 near its minimum range.
MIN_SIGMA_CM = 0.5


def point_sigma_cm(spec, points_xy) -> np.ndarray:
    """Each end point's range error (cm), the sensor's eq. 1 at its distance from the robot."""
    P = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    return np.maximum(np.asarray(spec.sigma_cm(np.hypot(P[:, 0], P[:, 1])), dtype=float), MIN_SIGMA_CM)


class SurfaceMap:
    """Weighted moments of the end points per cell, in a grid of its own that grows.

    Parameters
    ----------
    cell_cm : float
    x0_cm, y0_cm : float
        World position of the grid's lower-left corner at the start.
    max_cells : int
        Largest side, in cells, the grid may grow to (an absurd pose's scan is not added).
    """

    GROW = 64

    def __init__(self, cell_cm: float = 5.0, x0_cm: float = 0.0, y0_cm: float = 0.0, max_cells: int = 4001):
        self.cell_cm = float(cell_cm)
        self.x0_cm = float(x0_cm)
        self.y0_cm = float(y0_cm)
        self.max_cells = int(max_cells)
        self.m = np.zeros((7, 0, 0))
        self.n_scans = 0

    def _include(self, xmin, xmax, ymin, ymax) -> bool:
        c = self.cell_cm
        _, H, W = self.m.shape
        q0 = math.floor((xmin - self.x0_cm) / c)
        q1 = math.floor((xmax - self.x0_cm) / c)
        r0 = math.floor((ymin - self.y0_cm) / c)
        r1 = math.floor((ymax - self.y0_cm) / c)
        if H and W and r0 >= 0 and q0 >= 0 and r1 < H and q1 < W:
            return True
        if H == 0:
            # the first points: a grid around them (its origin on the grid of cells from x0, y0)
            lr, lq = r0 - self.GROW, q0 - self.GROW
            nr, nq = r1 - r0 + 1 + 2 * self.GROW, q1 - q0 + 1 + 2 * self.GROW
            if max(nr, nq) > self.max_cells:
                return False
            self.x0_cm += lq * c
            self.y0_cm += lr * c
            self.m = np.zeros((7, nr, nq))
            return True
        g = self.GROW
        pr0 = -r0 + g if r0 < 0 else 0
        pq0 = -q0 + g if q0 < 0 else 0
        pr1 = r1 - H + 1 + g if r1 >= H else 0
        pq1 = q1 - W + 1 + g if q1 >= W else 0
        if max(H + pr0 + pr1, W + pq0 + pq1) > self.max_cells:
            return False
        self.m = np.pad(self.m, ((0, 0), (pr0, pr1), (pq0, pq1)))
        self.x0_cm -= pq0 * c
        self.y0_cm -= pr0 * c
        return True

    def add(self, pose, points_xy, sigma_cm) -> None:
        """Add a scan's end points (robot frame) seen from ``pose``, each weighted 1/σ²."""
        P = np.asarray(points_xy, dtype=float).reshape(-1, 2)
        sig = np.asarray(sigma_cm, dtype=float).reshape(-1)
        ok = np.all(np.isfinite(P), axis=1) & np.isfinite(sig) & (sig > 0)
        P, sig = P[ok], sig[ok]
        self.n_scans += 1
        if len(P) == 0:
            return
        wx, wy = se2.transform_points(pose, P)
        if not self._include(float(wx.min()), float(wx.max()), float(wy.min()), float(wy.max())):
            return
        _add_kernel(self.m, self.x0_cm, self.y0_cm, self.cell_cm, wx, wy, 1.0 / (sig * sig))


def refine(surface: SurfaceMap, points_xy, sigma_cm, init, prior, prior_cov, *, iterations: int = 8,
           patch_cells: int = 2, min_count: float = 6.0, max_ratio: float = 0.15, huber: float = 2.0):
    """Point-to-line maximum a posteriori pose; returns (pose (3,), covariance (3, 3), returns used).

    ``prior`` and ``prior_cov``: the prediction and its covariance (x_cm,
    y_cm, theta_rad); ``init``: where Gauss-Newton starts (e.g. the
    correlative search's pose). ``patch_cells``: half-width of the patch
    around a return's cell (2: 5 x 5 cells). A return is used when its patch
    holds at least ``min_count`` points and its smaller spread is at most
    ``max_ratio`` of its larger (a line). ``used`` below 3 means no result:
    the pose returned is then ``init``.
    """
    P = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    sig = np.asarray(sigma_cm, dtype=float).reshape(-1)
    ok = np.all(np.isfinite(P), axis=1) & np.isfinite(sig) & (sig > 0)
    P, sig = P[ok], sig[ok]
    init = np.asarray(init, dtype=float).reshape(3)
    out = np.zeros(_R_N)
    if surface.m.shape[1] == 0 or len(P) == 0:
        return init.copy(), np.asarray(prior_cov, dtype=float).copy(), 0
    info = np.linalg.inv(np.asarray(prior_cov, dtype=float).reshape(3, 3))
    _refine_kernel(surface.m, surface.x0_cm, surface.y0_cm, surface.cell_cm, np.ascontiguousarray(P[:, 0]),
                   np.ascontiguousarray(P[:, 1]), sig * sig, init, np.asarray(prior, dtype=float).reshape(3),
                   info, int(iterations), int(patch_cells), float(min_count), float(max_ratio), float(huber), out)
    used = int(out[12])
    if used < 3:
        return init.copy(), np.asarray(prior_cov, dtype=float).copy(), used
    Hm = out[3:12].reshape(3, 3)
    return out[:3].copy(), np.linalg.inv(Hm), used
