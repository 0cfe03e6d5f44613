"""The scan view: the current scan in the sensor frame, raw beside corrected.

Two views, one above the other:

- **Sensor frame**: a top view with the sensor at the origin and *forward
  up*, the robot's left on the left (screen x = -y_sensor, screen y =
  x_sensor, REP 103 sensor frame). Raw readings and NN-corrected readings are
  drawn in two colours, the sensor profile's range limits (10-300 cm for
  the PB9-01) as arcs across the field of view, a polar grid (rings every 50 cm, spokes every 30 deg), and lost beams
  (no return) as faint rays to the maximum range ending in a cross.
- **Range vs angle**: range per beam angle (left of the heading on the left,
  as in the top view), raw and corrected, with the correction
  (corrected - raw) below it.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from irmap_gui.core.spec import PB9_01

from irmap_gui.ui.pg_setup import pg

#: Ring spacing of the polar grid, cm.
RING_STEP_CM = 50.0
#: Spoke spacing of the polar grid, degrees.
SPOKE_STEP_DEG = 30.0

#: The legend's name for the corrected readings, by ``MapperSettings.correction``
#: (with raw correction they are the readings as mapped: the raw ones, limits applied).
CORRECTED_LABELS = {"nn": "NN-corrected", "raw": "as mapped (raw)"}
_LIGHT_COLOURS = {"raw": (230, 97, 1), "corrected": (31, 120, 180), "lost": (200, 30, 30),
                  "grid": (0, 0, 0, 45), "limit": (90, 90, 90)}
_DARK_COLOURS = {"raw": (253, 184, 99), "corrected": (128, 185, 240), "lost": (255, 110, 110),
                 "grid": (255, 255, 255, 50), "limit": (170, 170, 170)}


def sensor_to_screen(range_cm, angle_rad):
    """Screen coordinates of readings in the top view (forward up, left on the left).

    Parameters
    ----------
    range_cm, angle_rad : (n,) array_like
        Readings and their beam angles (counter-clockwise, 0 = straight ahead).

    Returns
    -------
    (n, 2) ndarray
        ``(-r sin a, r cos a)``: x to the robot's right, y forward.
    """
    r = np.asarray(range_cm, float)
    a = np.asarray(angle_rad, float)
    return np.column_stack([-r * np.sin(a), r * np.cos(a)])


def _arc(radius, a0, a1, n=64):
    a = np.linspace(a0, a1, n)
    xy = sensor_to_screen(np.full(n, radius), a)
    return xy[:, 0], xy[:, 1]


def _as_beams(name, values, n=None) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of beams, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name} has {a.shape[0]} beams but angles_rad has {n}")
    return a


class ScanView(QtWidgets.QWidget):
    """The current scan: raw and NN-corrected readings, limits, lost beams.

    Parameters
    ----------
    parent : QWidget, optional

    Attributes
    ----------
    n_beams, n_lost, n_beyond : int
        Of the last scan: beams, beams with no return (raw NaN), and corrected
        readings at or beyond the maximum range (the mapper counts those as
        no return too).
    """

    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.n_beams = 0
        self.n_lost = 0
        self.n_beyond = 0
        self._limits: tuple[float, float, float, float] | None = None  # min, max, a0, a1
        self._colours = _LIGHT_COLOURS
        self._build_ui()
        self._apply_palette()

    # -- construction --------------------------------------------------------

    def _build_ui(self) -> None:
        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        # both views stacked: the top view is half a disc, so a dock taller
        # than it is wide would leave most of a single view empty
        self.splitter = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical, self)
        self.splitter.setChildrenCollapsible(False)
        layout.addWidget(self.splitter)

        # top view in the sensor frame
        self.polar_widget = pg.GraphicsLayoutWidget()
        self.polar = self.polar_widget.addPlot()
        self.polar.setAspectLocked(True, ratio=1.0)
        self.polar.setMenuEnabled(False)
        self.polar.hideButtons()
        self.polar.setLabel("bottom", "right of the heading", units="cm")
        self.polar.setLabel("left", "forward", units="cm")
        for side in ("bottom", "left"):
            self.polar.getAxis(side).enableAutoSIPrefix(False)
        self.polar.showGrid(x=False, y=False)
        self.polar_legend = self.polar.addLegend(offset=(8, 8))

        self.grid_curve = pg.PlotCurveItem(connect="finite")
        self.limit_curve = pg.PlotCurveItem(connect="finite")
        self.lost_rays = pg.PlotCurveItem(connect="pairs")
        self.lost_crosses = pg.ScatterPlotItem(symbol="x", size=9)
        self.raw_scatter = pg.ScatterPlotItem(symbol="o", size=5)
        self.corrected_curve = pg.PlotCurveItem(connect="finite")
        self.corrected_scatter = pg.ScatterPlotItem(symbol="o", size=5)
        self.sensor_marker = pg.ScatterPlotItem(symbol="t1", size=12)
        for z, item in enumerate((self.grid_curve, self.limit_curve, self.lost_rays,
                                  self.lost_crosses, self.raw_scatter, self.corrected_curve,
                                  self.corrected_scatter, self.sensor_marker)):
            item.setZValue(z)
            self.polar.addItem(item)
        self.polar_legend.addItem(self.raw_scatter, "raw")
        self.polar_legend.addItem(self.corrected_scatter, CORRECTED_LABELS["nn"])
        self.polar_legend.addItem(self.lost_crosses, "no return")
        self.ring_labels: list[pg.TextItem] = []
        #: the line above both plots: "91 beams · 3 lost" (plus readings beyond range)
        self.status_text = ""
        self.splitter.addWidget(self.polar_widget)

        # range against beam angle
        self.range_widget = pg.GraphicsLayoutWidget()
        self.range_plot = self.range_widget.addPlot(row=0, col=0)
        self.range_plot.setLabel("left", "range", units="cm")
        self.range_plot.getAxis("left").enableAutoSIPrefix(False)
        self.range_plot.invertX(True)  # left of the heading (positive angles) on the left
        self.range_plot.showGrid(x=True, y=True, alpha=0.25)
        self.range_plot.hideButtons()
        # no legend here: the top view's names the colours, a second would cover data
        self.raw_range = pg.PlotDataItem(symbol="o", symbolSize=4, connect="finite")
        self.corrected_range = pg.PlotDataItem(symbol="o", symbolSize=4, connect="finite")
        self.lost_range = pg.ScatterPlotItem(symbol="x", size=9)
        self.min_line = pg.InfiniteLine(angle=0, movable=False)
        self.max_line = pg.InfiniteLine(angle=0, movable=False)
        for item in (self.min_line, self.max_line, self.raw_range, self.corrected_range,
                     self.lost_range):
            self.range_plot.addItem(item)
        self.range_widget.nextRow()
        self.correction_plot = self.range_widget.addPlot(row=1, col=0)
        self.correction_plot.setXLink(self.range_plot)
        self.correction_plot.invertX(True)
        self.correction_plot.setLabel("left", "corrected − raw", units="cm")
        self.correction_plot.getAxis("left").enableAutoSIPrefix(False)
        self.correction_plot.setLabel("bottom", "beam angle (deg, + = left)")
        self.correction_plot.showGrid(x=True, y=True, alpha=0.25)
        self.correction_plot.hideButtons()
        self.correction_curve = pg.PlotDataItem(symbol="o", symbolSize=3, connect="finite")
        self.correction_plot.addItem(self.correction_curve)
        self.correction_plot.addItem(pg.InfiniteLine(pos=0.0, angle=0, movable=False,
                                                     pen=pg.mkPen(128, 128, 128)))
        self.range_widget.ci.layout.setRowStretchFactor(0, 3)
        self.range_widget.ci.layout.setRowStretchFactor(1, 1)
        self.splitter.addWidget(self.range_widget)
        self.splitter.setStretchFactor(0, 3)
        self.splitter.setStretchFactor(1, 2)

        # the hovered beam, marked in both views
        self.beam_ray = pg.PlotCurveItem()
        self.beam_ray.setZValue(-1)
        self.polar.addItem(self.beam_ray, ignoreBounds=True)
        self.beam_line = pg.InfiniteLine(angle=90, movable=False)
        self.range_plot.addItem(self.beam_line, ignoreBounds=True)
        self.beam_line.setVisible(False)

        # the beam under the mouse, in either tab
        self.beam_label = QtWidgets.QLabel(self)
        self.beam_label.setObjectName("beamReadout")
        self.beam_label.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        # a fixed height: the plots must not jump when the first text appears
        self.beam_label.setFixedHeight(self.beam_label.fontMetrics().height() + 4)
        layout.addWidget(self.beam_label)
        self._beams = None  # (angles, raw, corrected) of the scan shown
        self._hover_angle = None  # beam angle under the mouse, to refresh with new scans
        # every mouse move, from the viewports (the scenes' sigMouseMoved drops fast ones)
        for w in (self.polar_widget, self.range_widget):
            w.viewport().setMouseTracking(True)
            w.viewport().installEventFilter(self)

    def _apply_palette(self) -> None:
        pal = self.palette()
        bg = pal.color(QtGui.QPalette.ColorRole.Base)
        fg = pal.color(QtGui.QPalette.ColorRole.WindowText)
        self._colours = _DARK_COLOURS if bg.lightnessF() < 0.5 else _LIGHT_COLOURS
        c = self._colours
        for w in (self.polar_widget, self.range_widget):
            w.setBackground(bg)
        for plot in (self.polar, self.range_plot, self.correction_plot):
            for side in ("bottom", "left", "top", "right"):
                axis = plot.getAxis(side)
                axis.setPen(pg.mkPen(fg))
                axis.setTextPen(pg.mkPen(fg))
        for legend in (self.polar_legend,):
            legend.setLabelTextColor(fg)
            for _sample, label in legend.items:
                label.setText(label.text)  # setAttr alone does not re-render the text
            legend.setBrush(pg.mkBrush(bg.red(), bg.green(), bg.blue(), 200))
        self.grid_curve.setPen(pg.mkPen(c["grid"], width=1))
        self.limit_curve.setPen(pg.mkPen(c["limit"], width=1.5, style=QtCore.Qt.PenStyle.DashLine))
        lost = c["lost"]
        self.lost_rays.setPen(pg.mkPen(*lost, 70, width=1))
        self.lost_crosses.setPen(pg.mkPen(lost, width=1.5))
        self.lost_crosses.setBrush(pg.mkBrush(None))
        self.raw_scatter.setPen(None)
        self.raw_scatter.setBrush(pg.mkBrush(*c["raw"], 220))
        self.corrected_curve.setPen(pg.mkPen(*c["corrected"], 140, width=1))
        self.corrected_scatter.setPen(None)
        self.corrected_scatter.setBrush(pg.mkBrush(*c["corrected"], 240))
        self.sensor_marker.setPen(pg.mkPen(fg))
        self.sensor_marker.setBrush(pg.mkBrush(fg))
        self.raw_range.setPen(pg.mkPen(c["raw"], width=1))
        self.raw_range.setSymbolBrush(pg.mkBrush(c["raw"]))
        self.raw_range.setSymbolPen(None)
        self.corrected_range.setPen(pg.mkPen(c["corrected"], width=1))
        self.corrected_range.setSymbolBrush(pg.mkBrush(c["corrected"]))
        self.corrected_range.setSymbolPen(None)
        self.correction_curve.setPen(pg.mkPen(c["corrected"], width=1))
        self.correction_curve.setSymbolBrush(pg.mkBrush(c["corrected"]))
        self.correction_curve.setSymbolPen(None)
        self.lost_range.setPen(pg.mkPen(lost, width=1.5))
        self.lost_range.setBrush(pg.mkBrush(None))
        hover_pen = pg.mkPen(fg.red(), fg.green(), fg.blue(), 110, width=1)
        self.beam_ray.setPen(hover_pen)
        self.beam_line.setPen(hover_pen)
        limit_pen = pg.mkPen(c["limit"], width=1, style=QtCore.Qt.PenStyle.DashLine)
        self.min_line.setPen(limit_pen)
        self.max_line.setPen(limit_pen)
        self._show_status()
        for label in self.ring_labels:
            label.setColor(fg)

    def _name_correction(self, correction: str) -> None:
        text = CORRECTED_LABELS.get(correction, "as mapped")
        for sample, label in self.polar_legend.items:
            if sample.item is self.corrected_scatter and label.text != text:
                label.setText(text)

    def _show_status(self) -> None:
        # a title, not a text in data coordinates: it must not collide with
        # the grid labels however narrow the view is
        fg = self.palette().color(QtGui.QPalette.ColorRole.WindowText)
        # one title over both views, which now stand one above the other
        self.polar.setTitle(self.status_text or None, size="9pt", color=fg)

    def changeEvent(self, event: QtCore.QEvent) -> None:
        if event.type() == QtCore.QEvent.Type.PaletteChange:
            self._apply_palette()
        super().changeEvent(event)

    # -- public API ----------------------------------------------------------

    def set_scan(self, raw_cm, corrected_cm, angles_rad, min_cm: float = PB9_01.min_range_cm,
                 max_cm: float = PB9_01.r_max_cm, correction: str = "nn") -> None:
        """Show one scan.

        Parameters
        ----------
        raw_cm : (n,) array_like of float
            Raw readings, cm; NaN = no return.
        corrected_cm : (n,) array_like of float or None
            The same beams after the corrector (None: raw only).
        angles_rad : (n,) array_like of float
            Beam angles in the sensor frame, counter-clockwise (0 = ahead).
        min_cm, max_cm : float
            The sensor's distance range, drawn as arcs (the profile's minimum
            range and R_max; default the PB9-01's).
        correction : str
            The correction that made ``corrected_cm`` (``MapperSettings.correction``),
            named in the legend: "NN-corrected" for ``nn``, "as mapped" otherwise.

        Raises
        ------
        ValueError
            For arrays of different lengths or non-finite angles or limits.
        """
        angles = _as_beams("angles_rad", angles_rad)
        n = angles.shape[0]
        if not np.all(np.isfinite(angles)):
            raise ValueError("angles_rad must be finite")
        raw = _as_beams("raw_cm", raw_cm, n)
        corrected = None if corrected_cm is None else _as_beams("corrected_cm", corrected_cm, n)
        min_cm, max_cm = float(min_cm), float(max_cm)
        if not (math.isfinite(min_cm) and math.isfinite(max_cm) and 0.0 <= min_cm < max_cm):
            raise ValueError(f"need 0 <= min_cm < max_cm, got {min_cm} and {max_cm}")

        self._name_correction(correction)
        lost = ~np.isfinite(raw)
        self._beams = (angles, raw, corrected)
        self.n_beams = n
        self.n_lost = int(lost.sum())
        self.n_beyond = 0 if corrected is None else int(np.sum(np.isfinite(corrected) & (corrected >= max_cm)))

        a0, a1 = (float(angles.min()), float(angles.max())) if n else (-math.pi / 2, math.pi / 2)
        limits = (min_cm, max_cm, a0, a1)
        if limits != self._limits:
            self._limits = limits
            self._draw_frame(*limits)

        ok = ~lost
        self.raw_scatter.setData(pos=sensor_to_screen(raw[ok], angles[ok]))
        if corrected is not None:
            cok = np.isfinite(corrected)
            xy = sensor_to_screen(np.where(cok, corrected, np.nan), angles)
            self.corrected_curve.setData(xy[:, 0], xy[:, 1])
            self.corrected_scatter.setData(pos=xy[cok])
        else:
            self.corrected_curve.setData([], [])
            self.corrected_scatter.setData([])
        ends = sensor_to_screen(np.full(self.n_lost, max_cm), angles[lost])
        starts = sensor_to_screen(np.full(self.n_lost, min_cm), angles[lost])
        rays = np.empty((2 * self.n_lost, 2))
        rays[0::2], rays[1::2] = starts, ends
        self.lost_rays.setData(rays[:, 0], rays[:, 1])
        self.lost_crosses.setData(pos=ends)

        deg = np.degrees(angles)
        _set_curve(self.raw_range, deg, raw)
        if corrected is not None:
            _set_curve(self.corrected_range, deg, corrected)
            _set_curve(self.correction_curve, deg, corrected - raw)
        else:
            self.corrected_range.setData([], [])
            self.correction_curve.setData([], [])
        self.lost_range.setData(deg[lost], np.full(self.n_lost, max_cm))

        text = f"{n} beams · {self.n_lost} lost"
        if self.n_beyond:
            text += f" · {self.n_beyond} ≥ {max_cm:g} cm"
        self.status_text = text
        self._show_status()
        if self._hover_angle is not None:
            self._show_beam(self._hover_angle)  # the mouse rests on a beam: new values

    def clear(self) -> None:
        """Show no scan (the grid and limits stay)."""
        for item in (self.raw_scatter, self.corrected_scatter, self.lost_crosses, self.lost_range):
            item.setData([])
        for item in (self.corrected_curve, self.lost_rays, self.raw_range, self.corrected_range,
                     self.correction_curve):
            item.setData([], [])
        self.n_beams = self.n_lost = self.n_beyond = 0
        self._beams = None
        self.beam_label.setText("")
        self.beam_ray.setData([], [])
        self.beam_line.setVisible(False)
        self.status_text = ""
        self._show_status()

    def beam_at_angle(self, angle_rad: float) -> int | None:
        """Index of the beam of the shown scan nearest to an angle (None: no scan)."""
        if self._beams is None or len(self._beams[0]) == 0:
            return None
        return int(np.argmin(np.abs(self._beams[0] - angle_rad)))

    def beam_text(self, i: int) -> str:
        """One line about beam ``i`` of the shown scan: angle, raw, corrected."""
        angles, raw, corrected = self._beams
        text = f"beam {i}  {math.degrees(angles[i]):+6.1f}°  "
        if not np.isfinite(raw[i]):
            return text + "no return"
        text += f"raw {raw[i]:6.1f} cm"
        if corrected is not None and np.isfinite(corrected[i]):
            text += f"  corrected {corrected[i]:6.1f} cm  ({corrected[i] - raw[i]:+.1f})"
        return text

    def _show_beam(self, angle_rad: float) -> None:
        self._hover_angle = angle_rad
        i = self.beam_at_angle(angle_rad)
        self.beam_label.setText("" if i is None else self.beam_text(i))
        if i is None or self._limits is None:
            self.beam_ray.setData([], [])
            self.beam_line.setVisible(False)
            return
        a = float(self._beams[0][i])
        xy = sensor_to_screen([0.0, self._limits[1]], [a, a])
        self.beam_ray.setData(xy[:, 0], xy[:, 1])
        self.beam_line.setValue(math.degrees(a))
        self.beam_line.setVisible(True)

    def eventFilter(self, obj, event) -> bool:
        kind = event.type()
        if kind == QtCore.QEvent.Type.MouseMove:
            for w, handler in ((self.polar_widget, self._on_polar_mouse),
                               (self.range_widget, self._on_range_mouse)):
                if obj is w.viewport():
                    handler(w.mapToScene(event.position().toPoint()))
        elif kind == QtCore.QEvent.Type.Leave and obj in (self.polar_widget.viewport(),
                                                        self.range_widget.viewport()):
            self._hover_angle = None
            self.beam_label.setText("")
            self.beam_ray.setData([], [])
            self.beam_line.setVisible(False)
        return super().eventFilter(obj, event)

    def _on_polar_mouse(self, scene_pos) -> None:
        vb = self.polar.getViewBox()
        if not vb.sceneBoundingRect().contains(scene_pos):
            return
        p = vb.mapSceneToView(scene_pos)
        if p.y() <= 0 and abs(p.x()) < 1e-9:
            return
        # screen x = -r sin a, screen y = r cos a
        self._show_beam(math.atan2(-p.x(), p.y()))

    def _on_range_mouse(self, scene_pos) -> None:
        for plot in (self.range_plot, self.correction_plot):
            vb = plot.getViewBox()
            if vb.sceneBoundingRect().contains(scene_pos):
                self._show_beam(math.radians(vb.mapSceneToView(scene_pos).x()))
                return

    # -- the fixed frame: grid, limits ----------------------------------------

    def _draw_frame(self, min_cm, max_cm, a0, a1) -> None:
        fov_lo, fov_hi = min(a0, -math.pi / 2), max(a1, math.pi / 2)
        xs, ys = [], []
        # rings every RING_STEP_CM over the half plane ahead
        radii = np.arange(RING_STEP_CM, max_cm + 1e-9, RING_STEP_CM)
        for r in radii:
            x, y = _arc(r, fov_lo, fov_hi)
            xs += [x, [np.nan]]
            ys += [y, [np.nan]]
        spokes = np.arange(-90.0, 90.0 + 1e-9, SPOKE_STEP_DEG)
        for s in np.radians(spokes):
            xy = sensor_to_screen([0.0, max_cm], [s, s])
            xs += [xy[:, 0], [np.nan]]
            ys += [xy[:, 1], [np.nan]]
        self.grid_curve.setData(np.concatenate(xs), np.concatenate(ys))

        # the distance range across the field of view, closed by its edge beams
        xs, ys = [], []
        for r in (min_cm, max_cm):
            x, y = _arc(r, a0, a1)
            xs += [x, [np.nan]]
            ys += [y, [np.nan]]
        for a in (a0, a1):
            xy = sensor_to_screen([min_cm, max_cm], [a, a])
            xs += [xy[:, 0], [np.nan]]
            ys += [xy[:, 1], [np.nan]]
        self.limit_curve.setData(np.concatenate(xs), np.concatenate(ys))
        self.sensor_marker.setData(pos=[(0.0, 0.0)])

        for label in self.ring_labels:
            self.polar.removeItem(label)
        self.ring_labels = []
        fg = self.palette().color(QtGui.QPalette.ColorRole.WindowText)
        for r in list(radii[1::2]) + [max_cm]:
            if r > max_cm or any(abs(r - float(lbl.r)) < 1e-9 for lbl in self.ring_labels):
                continue
            label = pg.TextItem(f"{r:g} cm", anchor=(0.5, 0.0), color=fg)
            label.r = r
            # just below the right edge of the field of view, where no beam is
            xy = sensor_to_screen([r], [a0])[0]
            label.setPos(xy[0], xy[1])
            self.polar.addItem(label, ignoreBounds=True)
            self.ring_labels.append(label)
        for s in spokes:
            if abs(s) < 1e-9 or abs(abs(s) - 90.0) < 1e-9:
                continue
            label = pg.TextItem(f"{s:+.0f}°", anchor=(0.5, 1.0), color=fg)
            label.r = -1.0
            xy = sensor_to_screen([max_cm * 1.04], [math.radians(s)])[0]
            label.setPos(*xy)
            self.polar.addItem(label, ignoreBounds=True)
            self.ring_labels.append(label)

        self.polar.setRange(xRange=(-max_cm * 1.05, max_cm * 1.12),
                            yRange=(min(0.0, max_cm * math.cos(max(abs(a0), abs(a1)))), max_cm * 1.08),
                            padding=0.03)
        self.min_line.setValue(min_cm)
        self.max_line.setValue(max_cm)
        self.range_plot.setXRange(math.degrees(a0), math.degrees(a1), padding=0.02)
        self.range_plot.setYRange(0.0, max_cm * 1.05, padding=0)


def _set_curve(item, x, y) -> None:
    """A curve with gaps at its NaNs; none at all when every value is NaN
    (pyqtgraph would compute its bounds from nothing but NaN)."""
    if np.isfinite(y).any():
        item.setData(x, y)
    else:
        item.setData([], [])
