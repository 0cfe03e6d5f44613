"""A scan's sweep, for the mapper's deskew: when each beam was measured, and
each beam's direction and range as seen from the sensor's pose at the scan's
stamp (docs/mapping.md, *Deskew*).

The mapper keeps the state (the previous mapped scan's pose and time); these
are the pure parts, one scan at a time, so that a run computes what steps
compute, to the bit.
"""

from __future__ import annotations

import math

import numpy as np

from irmap_gui.core.spec import MountPose, SensorSpec

#: Deskew only across a gap of at most this long since the previous mapped
#: scan (s): over a longer one its pose says little of the motion in this sweep.
DESKEW_MAX_GAP_S = 1.0


def sweep_of(spec: SensorSpec):
    """``(sweep_s, unit)``: the sensor's sweep time and each beam's time within
    a sweep of 1 s relative to the scan's stamp (the end: <= 0), or None when
    the sensor measures all beams at once."""
    from irmap_gui.core.pose.deskew import beam_times

    sweep = float(getattr(spec, "sweep_s", 0.0))
    if not sweep > 0.0:
        return None
    direction = -1 if getattr(spec, "sweep", "ccw") == "cw" else 1
    return sweep, beam_times(0.0, int(spec.n_beams), 1.0, direction, "end")


def twist(a, b, dt: float) -> tuple[float, float, float]:
    """(v_x, v_y, w): the constant-velocity SE(2) motion from pose ``a`` to
    ``b`` in ``dt`` s, in ``a``'s frame (as ``core.pose.se2.log``)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = float(b[0] - a[0]), float(b[1] - a[1])
    x, y = c * dx + s * dy, -s * dx + c * dy
    th = (float(b[2] - a[2]) + math.pi) % (2.0 * math.pi) - math.pi
    if abs(th) < 1e-9:
        k = 1.0 - th * th / 12.0
    else:
        k = (th / 2.0) / math.tan(th / 2.0)
    h = th / 2.0
    return (k * x + h * y) / dt, (-h * x + k * y) / dt, th / dt


def deskew_scan(prev, cur, dt: float, sweep: float, unit, angles, mount: MountPose, z_row, ret):
    """One scan's beams as the kernel traces them from the stamp's sensor pose.

    Parameters
    ----------
    prev, cur : (3,) poses of the previous mapped scan and of this one
    dt : float
        Time between them (s), > 0.
    sweep, unit : as :func:`sweep_of` gives them
    angles : (B,) beam angles in the sensor frame (rad)
    mount : MountPose
    z_row : (B,) readings (cm) as the kernel takes them
    ret : (B,) bool, the beams that returned

    Returns
    -------
    (cos_row, sin_row, z_row) or None
        Each beam's direction and range to the same end point, seen from the
        sensor's position at the stamp (beams without a return keep their
        range and turn with their heading); None when the robot stood still
        (every beam from the stamp's pose, as without deskew).
    """
    vx, vy, w = twist(prev, cur, dt)
    if vx == 0.0 and vy == 0.0 and w == 0.0:
        return None
    mx, my = mount.x_cm, mount.y_cm
    tau = min(sweep, dt) * unit  # (B,) s before the stamp
    # each beam's robot pose in the stamp's frame (SE(2) exp of the twist times tau)
    th = w * tau
    c, sn = np.cos(th), np.sin(th)
    if abs(w) * sweep < 1e-9:
        rx, ry = vx * tau, vy * tau
    else:
        sa, ca = sn / w, (1.0 - c) / w  # sin(th)/th and (1 - cos th)/th, times tau
        rx, ry = sa * vx - ca * vy, ca * vx + sa * vy
    # the beam's sensor origin, less the stamp's
    ox = rx + (c * mx - sn * my - mx)
    oy = ry + (sn * mx + c * my - my)
    head = th + angles
    hc, hs = np.cos(head), np.sin(head)
    zr = np.where(ret, z_row, 0.0)
    ex = ox + zr * hc
    ey = oy + zr * hs
    zn = np.where(ret, np.hypot(ex, ey), 1.0)
    return np.where(ret, ex / zn, hc), np.where(ret, ey / zn, hs), np.where(ret, zn, z_row)
