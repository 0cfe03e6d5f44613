"""The graphics items drawn on the map: the scale bar, the view box, the cell grid, the robot.

Helpers of :mod:`irmap_gui.ui.map_view`.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from irmap_gui.ui.map_geometry import format_length_cm, grid_rect, nice_length_cm
from irmap_gui.ui.pg_setup import pg

#: Outline of the robot in its own frame (x forward, y left), cm: a 40 x 30 cm
#: body with chamfered front corners, like the small lab robots the PB9-01
#: rides on.
ROBOT_OUTLINE_CM = np.array([
    (-20.0, -15.0), (14.0, -15.0), (20.0, -9.0), (20.0, 9.0), (14.0, 15.0),
    (-20.0, 15.0),
])

#: Heading mark: a triangle pointing forward, cm in the robot frame.
ROBOT_HEADING_CM = np.array([(16.0, 0.0), (2.0, -7.0), (2.0, 7.0)])

#: The robot's fill colour (RGBA).
ROBOT_FILL = (255, 140, 0, 170)

class ScaleBar(pg.ScaleBar):
    """A scale bar whose length follows the zoom (a 1-2-5 length, in cm or m)."""

    def __init__(self, fraction: float = 0.2, **kwargs):
        super().__init__(size=100.0, **kwargs)
        self._fraction = fraction
        self.text.fill = pg.mkBrush(255, 255, 255, 200)
        self.text.setColor((0, 0, 0))
        self.text.setText(format_length_cm(self.size))

    def updateBar(self):
        view = self.parentItem()
        if view is None:
            return
        width_cm = view.viewRect().width()
        self.size = nice_length_cm(self._fraction * width_cm)
        label = format_length_cm(self.size)
        if label != self.text.toPlainText():  # setText re-lays out HTML: only on change
            self.text.setText(label)
        super().updateBar()


class MapViewBox(pg.ViewBox):
    """A ViewBox that tells when the user drags the map (which ends following)."""

    sigPannedByUser = QtCore.Signal()

    def mouseDragEvent(self, ev, axis=None):
        super().mouseDragEvent(ev, axis)
        if ev.isAccepted() and ev.button() == QtCore.Qt.MouseButton.LeftButton:
            self.sigPannedByUser.emit()


def polygon_path(points) -> QtGui.QPainterPath:
    path = QtGui.QPainterPath()
    path.moveTo(*points[0])
    for p in points[1:]:
        path.lineTo(*p)
    path.closeSubpath()
    return path


class CellGridItem(pg.GraphicsObject):
    """Faint lines on the cell edges, drawn only where the view is zoomed in
    far enough to tell cells apart (a cell at least ``min_px`` pixels wide)."""

    def __init__(self, min_px: float = 16.0):
        super().__init__()
        self.min_px = min_px
        self._frame = None  # (rows, cols, cell_cm, x0_cm, y0_cm)
        self._rect = QtCore.QRectF()
        self.pen = pg.mkPen(0, 0, 0, 40, width=1)

    def set_grid(self, shape, cell_cm, x0_cm, y0_cm) -> None:
        self.prepareGeometryChange()
        self._frame = (int(shape[0]), int(shape[1]), float(cell_cm), float(x0_cm), float(y0_cm))
        self._rect = grid_rect(shape, cell_cm, x0_cm, y0_cm).normalized()
        self.update()

    def boundingRect(self) -> QtCore.QRectF:
        return self._rect

    def lines_in(self, view_rect: QtCore.QRectF, px_per_cm: float):
        """(xs, ys) of the cell edges inside a world rectangle, or None when too small."""
        if self._frame is None or px_per_cm * self._frame[2] < self.min_px:
            return None
        rows, cols, cell, x0, y0 = self._frame
        left, top = x0 - cell / 2.0, y0 + cell / 2.0
        area = view_rect.intersected(self._rect)
        if area.isEmpty():
            return np.zeros(0), np.zeros(0)
        j0 = max(0, int(math.ceil((area.left() - left) / cell)))
        j1 = min(cols, int(math.floor((area.right() - left) / cell)))
        i0 = max(0, int(math.ceil((top - area.bottom()) / cell)))
        i1 = min(rows, int(math.floor((top - area.top()) / cell)))
        return left + cell * np.arange(j0, j1 + 1), top - cell * np.arange(i0, i1 + 1)

    def paint(self, painter, *_args) -> None:
        view = self.getViewBox()
        if view is None:
            return
        vr = view.viewRect()
        width_px = view.width()
        if vr.width() <= 0 or width_px <= 0:
            return
        lines = self.lines_in(vr, width_px / vr.width())
        if lines is None:
            return
        xs, ys = lines
        r = self._rect.intersected(vr)
        painter.setPen(self.pen)
        for x in xs:
            painter.drawLine(QtCore.QPointF(x, r.top()), QtCore.QPointF(x, r.bottom()))
        for y in ys:
            painter.drawLine(QtCore.QPointF(r.left(), y), QtCore.QPointF(r.right(), y))


class RobotItem(QtWidgets.QGraphicsPathItem):
    """The robot outline and heading mark, in world cm (rotated by the pose)."""

    def __init__(self, outline_cm=ROBOT_OUTLINE_CM, heading_cm=ROBOT_HEADING_CM):
        super().__init__(polygon_path(np.asarray(outline_cm, float)))
        self.setPen(pg.mkPen((0, 0, 0), width=1.5))
        self.setBrush(pg.mkBrush(*ROBOT_FILL))
        self.heading = QtWidgets.QGraphicsPathItem(
            polygon_path(np.asarray(heading_cm, float)), self)
        self.heading.setPen(pg.mkPen((0, 0, 0), width=1))
        self.heading.setBrush(pg.mkBrush(20, 20, 20, 230))
        outline = np.asarray(outline_cm, float)
        self.length_cm = float(outline[:, 0].max() - outline[:, 0].min())

    def set_pose(self, x_cm: float, y_cm: float, theta_rad: float) -> None:
        # the view's y axis points up, so a positive item rotation (clockwise
        # on a y-down screen) is counter-clockwise in the world, as theta is
        self.setPos(x_cm, y_cm)
        self.setRotation(math.degrees(theta_rad))


def arrow_symbol(theta_rad: float) -> QtGui.QPainterPath:
    """A unit-size arrow for ScatterPlotItem, pointing along theta on screen.

    Headings are rounded to 2 degrees and the paths kept: ScatterPlotItem
    renders a symbol once per path object, so a new path every frame would
    be rendered every frame.
    """
    step = int(round(math.degrees(theta_rad) / 2.0)) % 180
    path = _ARROWS.get(step)
    if path is None:
        base = polygon_path([(0.5, 0.0), (-0.4, -0.35), (-0.2, 0.0), (-0.4, 0.35)])
        tr = QtGui.QTransform()
        # symbol space has y down: a counter-clockwise world angle is negative here
        tr.rotate(-2.0 * step)
        path = _ARROWS[step] = tr.map(base)
    return path


_ARROWS: dict[int, QtGui.QPainterPath] = {}


class PathLegend(pg.LegendItem):
    """Which path is which, in the map's bottom-left corner (shown while two are drawn).

    Parameters
    ----------
    view_box : pg.ViewBox
        The legend is a child of it, fixed on screen whatever the zoom.
    entries : list of (item, label)
    """

    def __init__(self, view_box, entries):
        super().__init__(offset=(10, -10), labelTextColor=(230, 230, 230), brush=pg.mkBrush(30, 30, 30, 180),
                         pen=pg.mkPen(90, 90, 90))
        self.setParentItem(view_box)
        for item, label in entries:
            self.addItem(item, label)
        self.setZValue(40)
        self.setVisible(False)


_TRAJECTORY_PEN = dict(color=(231, 41, 138), width=2)  # magenta: apart from every layer's colours
#: The odometry's path, drawn under the corrected one when a pose stage corrects it.
_ODOMETRY_PEN = dict(color=(255, 160, 0), width=1.5, style=QtCore.Qt.PenStyle.DashLine)
#: Above this many points on screen the trajectory is drawn without antialiasing.
_TRAJECTORY_ANTIALIAS_MAX = 4000


class PathsLayer:
    """The paths on the map: the trajectory the map is made at and, when a pose stage corrects it, the odometry's.

    Each is thinned to the view (:func:`~irmap_gui.ui.map_geometry.thin_polyline`)
    and drawn again only when its points or the view changed. Two paths come
    with a legend that says which is which.

    Parameters
    ----------
    view_box : pg.ViewBox
        Where the curves go.
    """

    def __init__(self, view_box):
        # connect="finite": a NaN pose breaks the line instead of spoiling it
        self.trajectory_curve = pg.PlotCurveItem(pen=pg.mkPen(**_TRAJECTORY_PEN), antialias=True,
                                                 connect="finite")
        self.trajectory_curve.setZValue(10)
        view_box.addItem(self.trajectory_curve)
        self.odometry_curve = pg.PlotCurveItem(pen=pg.mkPen(**_ODOMETRY_PEN), antialias=True,
                                               connect="finite")
        self.odometry_curve.setZValue(9)
        view_box.addItem(self.odometry_curve)
        self.legend = PathLegend(view_box, [(self.trajectory_curve, "corrected path"),
                                            (self.odometry_curve, "odometry")])
        self._keys = [None, None]

    @staticmethod
    def paths_of(snap) -> tuple[np.ndarray, np.ndarray]:
        """A snapshot's (trajectory, odometry) paths as (N, 2) cm arrays; empty where it has none."""
        from irmap_gui.ui.map_geometry import points_of

        paths = (None, None) if snap is None else (snap.trajectory, snap.odometry_trajectory)
        return tuple(points_of(p) if p is not None else np.zeros((0, 2)) for p in paths)

    def clear(self) -> None:
        self.trajectory_curve.setData([], [])
        self.odometry_curve.setData([], [])
        self.legend.setVisible(False)
        self._keys = [None, None]

    def draw(self, trajectory, odometry, rect, px_per_cm) -> None:
        """Draw the (N, 2) paths in cm (``odometry`` empty for one path) for the view ``rect``."""
        for k, (curve, traj) in enumerate(((self.trajectory_curve, trajectory),
                                           (self.odometry_curve, odometry))):
            self._keys[k] = self._draw_path(curve, traj, self._keys[k], rect, px_per_cm)
        # two paths only when the poses are corrected: then say which is which
        self.legend.setVisible(len(odometry) > 0)

    @staticmethod
    def _draw_path(curve, traj, drawn_key, rect, px):
        """Draw ``traj`` thinned to the view; returns the key of what is drawn."""
        from irmap_gui.ui.map_geometry import thin_polyline

        if len(traj) == 0:
            if drawn_key is not None:
                curve.setData([], [])
            return None
        rect = rect if px else None
        # the key holds the array itself, so its identity cannot be reused
        key = (traj, None if rect is None else rect.getRect())
        if drawn_key is not None and drawn_key[0] is traj and drawn_key[1] == key[1]:
            return drawn_key  # drawn already for this path and view
        shown = thin_polyline(traj, rect, 1.0 / px if px else 0.0)
        # antialiased strokes cost ~5x more: smooth lines only while they are cheap
        curve.opts["antialias"] = len(shown) <= _TRAJECTORY_ANTIALIAS_MAX
        curve.setData(shown[:, 0], shown[:, 1])
        return key
