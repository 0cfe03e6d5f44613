"""SE(2) helpers on (x_cm, y_cm, theta_rad) triples and (N, 3) arrays."""

from __future__ import annotations

import math

import numpy as np


def wrap(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def _compose1(a, b) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def compose(a, b) -> np.ndarray:
    """``a ∘ b``: pose ``b`` (given in the frame of ``a``) in the world. Broadcasts over rows."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape == (3,) and b.shape == (3,):  # one pose: scalar arithmetic, far cheaper than stacking
        return _compose1(a, b)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    out[..., 1] = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    out[..., 2] = a[..., 2] + b[..., 2]
    return out


def inverse(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], -a[..., 2]], axis=-1)


def between(a, b) -> np.ndarray:
    """``a⁻¹ ∘ b``: pose ``b`` seen from pose ``a`` (heading wrapped)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape == (3,) and b.shape == (3,):
        c, s = math.cos(a[2]), math.sin(a[2])
        dx, dy = b[0] - a[0], b[1] - a[1]
        th = (b[2] - a[2] + math.pi) % (2.0 * math.pi) - math.pi
        return np.array([c * dx + s * dy, -s * dx + c * dy, th])
    d = compose(inverse(a), b)
    d[..., 2] = wrap(d[..., 2])
    return d


def log(d) -> np.ndarray:
    """Twist (v_x, v_y, w) of the constant-velocity motion that gives increment ``d`` in unit time."""
    d = np.asarray(d, dtype=float)
    x, y, th = d[..., 0], d[..., 1], wrap(d[..., 2])
    small = np.abs(th) < 1e-9
    ths = np.where(small, 1.0, th)
    # V(th)^-1 for SE(2): [[a, b], [-b, a]] with a = (th/2) cot(th/2), b = th/2
    half = ths / 2.0
    a = np.where(small, 1.0 - th * th / 12.0, half * np.cos(half) / np.where(small, 1.0, np.sin(half)))
    b = th / 2.0
    return np.stack([a * x + b * y, -b * x + a * y, th], axis=-1)


def exp(v) -> np.ndarray:
    """Inverse of :func:`log`."""
    v = np.asarray(v, dtype=float)
    vx, vy, th = v[..., 0], v[..., 1], v[..., 2]
    small = np.abs(th) < 1e-9
    ths = np.where(small, 1.0, th)
    sa = np.where(small, 1.0 - th * th / 6.0, np.sin(ths) / ths)
    ca = np.where(small, th / 2.0, (1.0 - np.cos(ths)) / ths)
    return np.stack([sa * vx - ca * vy, ca * vx + sa * vy, th], axis=-1)


def interpolate(a, b, s) -> np.ndarray:
    """Pose at fraction ``s`` (0 -> ``a``, 1 -> ``b``) of the constant-velocity SE(2) motion from a to b.

    ``s`` may be an array (one pose per value); values outside [0, 1]
    extrapolate the same motion.
    """
    s = np.asarray(s, dtype=float)
    v = log(between(a, b))
    return compose(np.asarray(a, dtype=float), exp(v * s[..., None]))


def transform_points(pose, points) -> tuple[np.ndarray, np.ndarray]:
    """World (x, y) arrays of (m, 2) robot-frame points seen from ``pose`` (x_cm, y_cm, theta_rad)."""
    x, y, t = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
    P = np.asarray(points, dtype=float).reshape(-1, 2)
    c, s = math.cos(t), math.sin(t)
    return x + c * P[:, 0] - s * P[:, 1], y + s * P[:, 0] + c * P[:, 1]
