"""The map view's geometry without Qt widgets: grid rectangles, boxes of change, lengths.

Helpers of :mod:`irmap_gui.ui.map_view`: where a grid lies in world cm, which
region of a map changed between two snapshots, how a grid that grew shifted,
a polyline thinned for drawing, a scale bar's length.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6 import QtCore

from irmap_gui.core.region import observed_box, union_box  # noqa: F401  (used by the view)
from irmap_gui.core.snapshot import MapSnapshot


def grid_rect(shape, cell_cm, x0_cm, y0_cm, row0=0, col0=0) -> QtCore.QRectF:
    """World rectangle of a grid block, as the flipping rect for ImageItem.setRect.

    The rectangle's top is the *upper* edge of row ``row0`` and its height is
    negative, so image row 0 lands at the largest y.
    """
    h, w = shape
    left = x0_cm - cell_cm / 2.0 + col0 * cell_cm
    top = y0_cm + cell_cm / 2.0 - row0 * cell_cm
    return QtCore.QRectF(left, top, w * cell_cm, -h * cell_cm)


def nice_length_cm(target_cm: float) -> float:
    """The largest 1-2-5 x 10**k length (cm) not above ``target_cm``."""
    if not math.isfinite(target_cm) or target_cm <= 0:
        return 1.0
    k = math.floor(math.log10(target_cm))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0 ** k <= target_cm:
            return m * 10.0 ** k
    return 10.0 ** k


def format_length_cm(length_cm: float) -> str:
    """A length for a scale bar: "50 cm", "2 m", "0.5 cm".

    >>> format_length_cm(50.0), format_length_cm(200.0), format_length_cm(0.5)
    ('50 cm', '2 m', '0.5 cm')
    """
    if length_cm >= 100.0:
        return f"{length_cm / 100.0:g} m"
    return f"{length_cm:g} cm"


def points_of(a) -> np.ndarray:
    """(N, 2) float array of points from a snapshot field (None or empty -> (0, 2))."""
    if a is None:
        return np.zeros((0, 2))
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2:
        return np.zeros((0, 2))
    return a


def thin_polyline(points: np.ndarray, rect: QtCore.QRectF | None, step_cm: float) -> np.ndarray:
    """The part of a polyline worth drawing at the current zoom.

    Drops points far outside ``rect`` (a segment with an end inside is kept
    whole; a NaN row breaks the line where the rest was dropped) and points
    that fall in the same ``step_cm`` square as the point before them, so a
    long trajectory costs what its on-screen pixels cost. The last point is
    always kept, so the line reaches the robot.

    Parameters
    ----------
    points : (N, 2) ndarray of float
        x, y in cm; NaN rows break the line.
    rect : QRectF or None
        The visible world rectangle (None: keep everything in view).
    step_cm : float
        About one pixel, in cm (<= 0: no thinning).

    Returns
    -------
    (M, 2) ndarray of float, M <= N + number of breaks
    """
    p = np.asarray(points, dtype=float)
    n = len(p)
    if n < 3:
        return p
    finite = np.all(np.isfinite(p), axis=1)
    keep = finite.copy()
    if rect is not None:
        m = 0.1 * max(rect.width(), rect.height())
        inside = finite & (p[:, 0] >= rect.left() - m) & (p[:, 0] <= rect.right() + m) \
            & (p[:, 1] >= rect.top() - m) & (p[:, 1] <= rect.bottom() + m)
        near = inside.copy()
        near[1:] |= inside[:-1]
        near[:-1] |= inside[1:]
        keep &= near
    if step_cm > 0:
        q = np.floor(np.where(finite[:, None], p, 0.0) / step_cm)
        same = np.zeros(n, dtype=bool)
        same[1:] = np.all(q[1:] == q[:-1], axis=1) & finite[1:] & finite[:-1] & keep[:-1]
        keep &= ~same
    keep[-1] = finite[-1]
    # a dropped stretch becomes one NaN (a break), not a straight jump
    out = np.where(keep[:, None], p, np.nan)
    gap = ~keep
    first_of_gap = gap.copy()
    first_of_gap[1:] &= ~gap[:-1]
    return out[keep | first_of_gap]


def is_frozen(a: np.ndarray) -> bool:
    """True if no writeable array lies beneath ``a`` (nobody can change it)."""
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return True


def diff_box(log_odds, counts, old_log_odds, old_counts) -> tuple | None:
    """Bounding box (row0, row1, col0, col1) of the cells that differ, or None."""
    diff = (log_odds != old_log_odds) | (counts != old_counts)
    rows = np.flatnonzero(diff.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(diff[rows[0]:rows[-1] + 1].any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def check_snapshot(snap: MapSnapshot) -> None:
    """Refuse a snapshot the view cannot place, with the field that is wrong."""
    if snap.log_odds.ndim != 2:
        raise ValueError(f"snapshot {snap.version}: log_odds must be 2-D, got shape {snap.log_odds.shape}")
    if snap.counts.shape != snap.log_odds.shape:
        raise ValueError(f"snapshot {snap.version}: counts shape {snap.counts.shape} does not match "
                         f"log_odds shape {snap.log_odds.shape}")
    if not (math.isfinite(snap.cell_cm) and snap.cell_cm > 0):
        raise ValueError(f"snapshot {snap.version}: cell_cm must be positive, got {snap.cell_cm!r}")
    if not (math.isfinite(snap.x0_cm) and math.isfinite(snap.y0_cm)):
        raise ValueError(f"snapshot {snap.version}: grid origin must be finite, "
                         f"got x0_cm={snap.x0_cm!r}, y0_cm={snap.y0_cm!r}")


def growth_shift(prev: MapSnapshot, snap: MapSnapshot) -> tuple[int, int] | None:
    """(d_row, d_col) of the old grid inside a grown one, or None if it is not one.

    A grown grid has the same cell size, a frame moved by whole cells, and
    contains every old cell: old cell (i, j) is new cell (i + d_row, j + d_col).
    """
    if float(snap.cell_cm) != float(prev.cell_cm):
        return None
    cell = float(snap.cell_cm)
    fc = (prev.x0_cm - snap.x0_cm) / cell
    fr = (snap.y0_cm - prev.y0_cm) / cell
    d_col, d_row = int(round(fc)), int(round(fr))
    if abs(fc - d_col) > 1e-6 or abs(fr - d_row) > 1e-6 or d_row < 0 or d_col < 0:
        return None
    ph, pw = prev.shape
    h, w = snap.shape
    if d_row + ph > h or d_col + pw > w:
        return None
    return d_row, d_col


def prev_is_on_screen(prev: MapSnapshot, snap: MapSnapshot) -> bool:
    """Do ``prev``'s arrays still hold what the view drew from them?

    True when nothing can have changed them since: the next version
    follows directly, or they are frozen (no writeable array beneath).
    """
    return snap.version == prev.version + 1 or (
        is_frozen(prev.log_odds) and is_frozen(prev.counts))


def region_to_redraw(prev: MapSnapshot, snap: MapSnapshot):
    """What to recolour after ``prev`` to show ``snap``: ``(mode, region)``, mode
    ``"region"`` (the changed box), ``"diff"`` (what differs) or ``"full"``."""
    h, w = snap.shape
    if snap.version == prev.version + 1:
        r0, r1, c0, c1 = (int(v) for v in snap.changed)
        r0, r1 = max(r0, 0), min(r1, h)
        c0, c1 = max(c0, 0), min(c1, w)
        if r0 >= r1 or c0 >= c1:
            return "region", None
        return "region", (r0, r1, c0, c1)
    # snapshots were skipped (or a run restarted): the changed region only
    # covers the last step, so find what differs from what is on screen
    if not prev_is_on_screen(prev, snap):
        # a mirror updated in place: what was drawn is no longer known
        return "full", (0, h, 0, w)
    if snap.log_odds is prev.log_odds and snap.counts is prev.counts:
        return "diff", None
    return "diff", diff_box(snap.log_odds, snap.counts, prev.log_odds, prev.counts)
