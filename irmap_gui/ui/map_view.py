"""The map view: the occupancy grid in world coordinates, with the robot on it.

:class:`MapView` draws :class:`irmap_gui.core.snapshot.MapSnapshot` objects.
The axes are world coordinates in cm (x right, y up, aspect locked). A grid's
row 0 is its largest y, so the image is placed with a flipping rectangle: the
top-left corner of cell (0, 0) is at (x0 - cell/2, y0 + cell/2) and the image
extends W * cell to the right and H * cell *down* (a negative height).

Only the changed part of a map is recoloured: the view keeps packed RGBA
display buffers of the whole grid and, for each snapshot, recolours the
snapshot's ``changed`` region (or, if it missed snapshots, the region that
differs from the last one it drew) before handing the same buffer back to
the image item, which wraps it without a copy. A grid that grows keeps its
old colours in the new buffer and has its margins coloured; any other new
grid is recoloured in full. Either way the view range stays where it was in
world coordinates, so what was under the view centre stays there.
The rules, and what they cost, are in ``docs/views.md``.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from irmap_gui.core.snapshot import MapSnapshot
from irmap_gui.ui import colormaps
from irmap_gui.ui.map_geometry import format_length_cm, thin_polyline  # noqa: F401  (public here too)
from irmap_gui.ui.map_geometry import (
    check_snapshot, diff_box, grid_rect, growth_shift, observed_box, points_of, prev_is_on_screen, region_to_redraw, union_box,
)
from irmap_gui.ui.map_items import (  # noqa: F401  (the robot's outline: public here too)
    ROBOT_FILL, ROBOT_HEADING_CM, ROBOT_OUTLINE_CM, CellGridItem, MapViewBox, PathLegend, PathsLayer, RobotItem,
    ScaleBar, arrow_symbol,
)
from irmap_gui.ui.map_levels import PooledImage
from irmap_gui.ui.map_readout import MapReadout
from irmap_gui.ui.pg_setup import pg

#: Layers the view can show.
LAYERS = ("global", "local", "counts")

#: The one name of each layer, in the layer list and the View menu alike.
LAYER_TITLES = {
    "global": "Global map",
    "local": "Last scan's evidence",
    "counts": "Observation counts",
}

#: Below this size on screen (pixels) the robot is also drawn as a marker of
#: fixed pixel size, so it stays visible on a zoomed-out 100 m map.
_ROBOT_MIN_PX = 14.0

#: Opacity of the global map under the evidence of the last scan.
_UNDERLAY_OPACITY = 0.35

#: Tint of truly occupied cells: green, apart from the map's greys and blues.
_TRUTH_RGBA = (0, 200, 70, 150)
_SCAN_BRUSH = (228, 26, 28, 230)


class MapView(QtWidgets.QWidget):
    """Occupancy grid, robot, trajectory and scan end points, in world cm.

    Parameters
    ----------
    parent : QWidget, optional
    toolbar : bool
        Show the view's own row of controls (fit, follow, layer, ground
        truth). A window that provides its own controls can hide it and call
        the methods.

    Signals
    -------
    hovered(dict)
        The cell under the mouse: ``x_cm``, ``y_cm``, ``row``, ``col``,
        ``inside`` (bool), ``p`` (p(occupied), None outside the grid),
        ``count`` (observations, None outside), ``evidence`` (the last
        scan's log-odds there, None when not in the local map) and ``layer``
        (the layer shown). Re-emitted with every snapshot while the mouse
        rests on the map, so the values stay current.
    follow_changed(bool)
        Following the robot was switched on or off (by the user dragging
        the map, by :meth:`fit`, or by :meth:`set_follow`).
    layer_changed(str)
        The layer shown changed (one of :data:`LAYERS`).
    """

    hovered = QtCore.Signal(dict)
    follow_changed = QtCore.Signal(bool)
    layer_changed = QtCore.Signal(str)

    def __init__(self, parent: QtWidgets.QWidget | None = None, *, toolbar: bool = True):
        super().__init__(parent)
        self._snap: MapSnapshot | None = None
        self._grid_key = None
        self._layer = "global"
        self._follow = False
        self._hover_world: tuple[float, float] | None = None
        self._marker_key = None
        self._observed = None  # box of observed cells of the grid drawn (for fit)
        self._global: PooledImage | None = None  # p(occupied) colours, with pooled levels
        self._counts: PooledImage | None = None  # observation counts; None = stale
        self._shown = None  # (packed array, level) on the image item
        self._counts_top = 1
        self._counts_max = 0
        #: what the last set_snapshot did, for tests and benchmarks: ``"region"``
        #: (the snapshot's changed region), ``"diff"`` (versions skipped, the
        #: box of differences), ``"full"`` (skipped versions of a live mirror),
        #: ``"grow"`` (old colours kept; the box recoloured inside them),
        #: ``"rebuild"`` or ``"none"``; and the box (row0, row1, col0, col1) or None.
        self.last_update: tuple[str, tuple | None] = ("none", None)

        self._build_ui(toolbar)
        self._apply_palette()
        self._set_layer_visuals()

    # -- construction --------------------------------------------------------

    def _build_ui(self, toolbar: bool) -> None:
        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.setSpacing(2)

        self._toolbar = QtWidgets.QWidget(self)
        bar = QtWidgets.QHBoxLayout(self._toolbar)
        bar.setContentsMargins(4, 2, 4, 2)
        self.fit_button = QtWidgets.QToolButton(self._toolbar)
        self.fit_button.setText("Fit")
        self.fit_button.setToolTip("Zoom to the observed part of the map")
        self.fit_button.clicked.connect(self.fit)
        self.follow_box = QtWidgets.QCheckBox("Follow robot", self._toolbar)
        self.follow_box.setToolTip("Keep the robot at the centre of the view")
        self.follow_box.toggled.connect(self.set_follow)
        self.layer_combo = QtWidgets.QComboBox(self._toolbar)
        for name in LAYERS:
            self.layer_combo.addItem(LAYER_TITLES[name], name)
        self.layer_combo.setToolTip("Which map to show")
        self.layer_combo.currentIndexChanged.connect(
            lambda i: self.set_layer(self.layer_combo.itemData(i)))
        bar.addWidget(self.fit_button)
        bar.addWidget(self.follow_box)
        bar.addWidget(QtWidgets.QLabel("Layer:", self._toolbar))
        bar.addWidget(self.layer_combo)
        self.truth_box = QtWidgets.QCheckBox("Ground truth", self._toolbar)
        self.truth_box.setToolTip("Tint the truly occupied cells (when a ground truth is known)")
        self.truth_box.setEnabled(False)
        self.truth_box.toggled.connect(self.show_truth)
        bar.addWidget(self.truth_box)
        bar.addStretch(1)
        layout.addWidget(self._toolbar)
        self._toolbar.setVisible(toolbar)

        self.graphics = pg.GraphicsLayoutWidget(self)
        layout.addWidget(self.graphics, 1)

        self.view_box = MapViewBox(lockAspect=True, enableMenu=False)
        self.view_box.setAspectLocked(True, ratio=1.0)
        self.view_box.disableAutoRange()
        self.view_box.sigPannedByUser.connect(self._on_user_pan)
        self.plot = pg.PlotItem(viewBox=self.view_box)
        self.plot.setLabel("bottom", "x", units="cm")
        self.plot.setLabel("left", "y", units="cm")
        for side in ("bottom", "left"):
            # ticks in plain cm: no "kcm" prefixes
            self.plot.getAxis(side).enableAutoSIPrefix(False)
        self.plot.hideButtons()
        self.graphics.addItem(self.plot, row=0, col=0)

        self.color_bar = pg.ColorBarItem(
            values=(0.0, 1.0), colorMap=colormaps.probability_colormap(),
            label="p(occupied)", interactive=False, colorMapMenu=False, width=16)
        self.color_bar.axis.setWidth(96)  # room for "0.5 unknown"
        self.graphics.addItem(self.color_bar, row=0, col=1)

        # the map image (global probability or counts), placed in world cm
        self.image = pg.ImageItem(axisOrder="row-major")
        self.image.setZValue(-10)
        self.view_box.addItem(self.image)
        # the last scan's evidence, over a faded global map
        self.local_image = pg.ImageItem(axisOrder="row-major")
        self.local_image.setZValue(-5)
        self.view_box.addItem(self.local_image)
        self.local_outline = QtWidgets.QGraphicsRectItem()
        self.local_outline.setPen(pg.mkPen((90, 90, 90), width=1, style=QtCore.Qt.PenStyle.DashLine))
        self.local_outline.setZValue(5)
        # the ground truth's occupied cells, tinted over any layer
        self.truth_image = pg.ImageItem(axisOrder="row-major")
        self.truth_image.setZValue(6)
        self.truth_image.setVisible(False)
        self.view_box.addItem(self.truth_image)
        self._truth_set = False
        # cell edges when zoomed in far enough to read single cells
        self.cell_grid = CellGridItem()
        self.cell_grid.setZValue(4)
        self.view_box.addItem(self.cell_grid)
        self.view_box.addItem(self.local_outline)

        self.paths = PathsLayer(self.view_box)
        self.trajectory_curve = self.paths.trajectory_curve
        self.odometry_curve = self.paths.odometry_curve
        self.path_legend = self.paths.legend
        self.scan_scatter = pg.ScatterPlotItem(
            size=5, pen=pg.mkPen(255, 255, 255, 160, width=0.8), brush=pg.mkBrush(*_SCAN_BRUSH))
        self.scan_scatter.setZValue(20)
        self.view_box.addItem(self.scan_scatter)
        self.robot = RobotItem()
        self.robot.setZValue(30)
        self.robot.setVisible(False)
        self.view_box.addItem(self.robot)
        self.robot_marker = pg.ScatterPlotItem(
            size=16, pen=pg.mkPen((0, 0, 0), width=1.2), brush=pg.mkBrush(*ROBOT_FILL[:3], 230))
        self.robot_marker.setZValue(31)
        self.view_box.addItem(self.robot_marker)

        self.scale_bar = ScaleBar(width=6, brush=(30, 30, 30), pen=(255, 255, 255), offset=(-20, -24))
        self.scale_bar.setParentItem(self.view_box)

        self.readout = MapReadout(self.graphics)

        # every mouse move, from the viewport itself: the scene's sigMouseMoved
        # drops moves that come fast, and the last one is where the mouse rests
        self.graphics.viewport().setMouseTracking(True)
        self.graphics.viewport().installEventFilter(self)
        self.view_box.sigRangeChanged.connect(self._on_range_changed)
        self.view_box.sigResized.connect(self._place_readout)

    def _apply_palette(self) -> None:
        pal = self.palette()
        bg = pal.color(QtGui.QPalette.ColorRole.Base)
        fg = pal.color(QtGui.QPalette.ColorRole.WindowText)
        self.graphics.setBackground(bg)
        for axis in (self.plot.getAxis("bottom"), self.plot.getAxis("left"),
                     self.plot.getAxis("top"), self.plot.getAxis("right"),
                     self.color_bar.axis, self.color_bar.getAxis("left"),
                     self.color_bar.getAxis("top"), self.color_bar.getAxis("bottom")):
            axis.setPen(pg.mkPen(fg))
            axis.setTextPen(pg.mkPen(fg))
        grid_pen = QtGui.QColor(128, 128, 128)
        self.image.setBorder(pg.mkPen(grid_pen, width=1))

    def changeEvent(self, event: QtCore.QEvent) -> None:
        if event.type() == QtCore.QEvent.Type.PaletteChange:
            self._apply_palette()
        super().changeEvent(event)

    # -- public API ----------------------------------------------------------

    @property
    def snapshot(self) -> MapSnapshot | None:
        """The snapshot on screen (None before the first)."""
        return self._snap

    def layer(self) -> str:
        """The layer shown: one of :data:`LAYERS`."""
        return self._layer

    def follow(self) -> bool:
        """Whether the view keeps the robot at its centre."""
        return self._follow

    @property
    def display_level(self) -> int:
        """The pooled level on screen: 0 = one pixel per cell, k = 2**k x 2**k cells."""
        return 0 if self._shown is None else self._shown[1]

    def display_rgba(self) -> np.ndarray | None:
        """(H, W, 4) uint8 RGBA of the base layer at full resolution (a read-only view).

        When zoomed out, the image item shows a pooled level of it instead
        (see :mod:`irmap_gui.ui.map_levels`); :attr:`display_level` says which.
        """
        base = self._base()
        if base is None:
            return None
        v = colormaps.unpack(base.packed(0))
        v = v.view()
        v.setflags(write=False)
        return v

    def set_snapshot(self, snapshot: MapSnapshot) -> None:
        """Show a snapshot, recolouring only what changed since the last one.

        Parameters
        ----------
        snapshot : MapSnapshot
            Kept (not copied) until the next call, and read again for the
            hover read-out and :meth:`fit`. Its arrays may be read-only views
            of a mirror that the producer updates in place: then the producer
            must hand over every version (consecutive ``version`` numbers),
            or the view recolours the whole map to stay correct.

        Raises
        ------
        ValueError
            For a snapshot whose arrays do not match or whose grid frame is
            not finite (nothing on screen changes then).
        """
        prev = self._snap
        if snapshot is prev:
            return
        check_snapshot(snapshot)
        key = (snapshot.shape, float(snapshot.cell_cm), float(snapshot.x0_cm), float(snapshot.y0_cm))
        h, w = snapshot.shape
        if prev is None or self._global is None:
            self._rebuild(snapshot, key)
            self.last_update = ("rebuild", (0, h, 0, w))
            self._snap = snapshot
            self.fit()
        elif snapshot.grid_changed or key != self._grid_key:
            old_view = self.view_box.viewRect()
            shift = growth_shift(prev, snapshot)
            if shift is not None and prev_is_on_screen(prev, snapshot):
                self.last_update = ("grow", self._grow(prev, snapshot, key, shift))
            else:
                self._rebuild(snapshot, key)
                self.last_update = ("rebuild", (0, h, 0, w))
            new_extent = grid_rect(snapshot.shape, snapshot.cell_cm, snapshot.x0_cm,
                                    snapshot.y0_cm).normalized()
            # the view stays on its world coordinates, unless the new grid
            # shares no ground with it (another run): then show the new map
            if not old_view.intersects(new_extent):
                self._snap = snapshot
                self.fit()
        else:
            mode, region = region_to_redraw(prev, snapshot)
            if region is not None:
                self._redraw_region(snapshot, region)
            self.last_update = (mode, region)
        self._snap = snapshot
        if self.cell_grid._frame is None or self.cell_grid._frame[:2] != snapshot.shape \
                or self.cell_grid._frame[2:] != self._grid_key[1:]:
            self.cell_grid.set_grid(snapshot.shape, *self._grid_key[1:])
        self._update_local(snapshot)
        self._update_overlays(snapshot)
        if self._follow:
            self._centre_on_robot()
        if self._hover_world is not None:
            self._emit_readout(*self._hover_world)

    def set_truth(self, occupied, cell_cm: float | None = None, x0_cm: float | None = None,
                  y0_cm: float | None = None) -> None:
        """Give the ground truth to compare the map with (None to forget it).

        Parameters
        ----------
        occupied : (H, W) array_like of bool, or an object with ``occupied``,
            ``cell_cm``, ``x0_cm``, ``y0_cm`` (a ground truth as saved beside
            the sample logs), or None
            Truly occupied cells, row 0 on top, in the truth's own grid frame
            (it need not be the map's).
        cell_cm, x0_cm, y0_cm : float
            The truth grid's frame, when ``occupied`` is an array.

        Raises
        ------
        ValueError
            For a mask that is not 2-D or a missing or non-positive cell size.
        """
        if occupied is None:
            self._truth_set = False
            self.truth_image.clear()
            self.truth_image.setVisible(False)
            with QtCore.QSignalBlocker(self.truth_box):
                self.truth_box.setChecked(False)
            self.truth_box.setEnabled(False)
            return
        if hasattr(occupied, "occupied"):
            cell_cm, x0_cm, y0_cm = occupied.cell_cm, occupied.x0_cm, occupied.y0_cm
            occupied = occupied.occupied
        mask = np.asarray(occupied, dtype=bool)
        if mask.ndim != 2 or 0 in mask.shape:
            raise ValueError(f"a ground truth must be a non-empty 2-D mask, got shape {mask.shape}")
        if cell_cm is None or x0_cm is None or y0_cm is None or not float(cell_cm) > 0:
            raise ValueError("a ground truth needs its grid frame: cell_cm > 0, x0_cm and y0_cm")
        rgba = np.zeros(mask.shape + (4,), dtype=np.uint8)
        rgba[mask] = _TRUTH_RGBA
        self.truth_image.setImage(rgba, autoLevels=False)
        self.truth_image.setRect(grid_rect(mask.shape, float(cell_cm), float(x0_cm), float(y0_cm)))
        self._truth_set = True
        self.truth_box.setEnabled(True)
        self.truth_image.setVisible(self.truth_box.isChecked())

    def show_truth(self, on: bool) -> None:
        """Tint the truly occupied cells (if a ground truth was given)."""
        on = bool(on) and self._truth_set
        with QtCore.QSignalBlocker(self.truth_box):
            self.truth_box.setChecked(on)
        self.truth_image.setVisible(on)

    def clear(self) -> None:
        """Forget the map (the view shows nothing until the next snapshot)."""
        self._snap = None
        self._grid_key = None
        self._global = None
        self._counts = None
        self._shown = None
        self._observed = None
        self.image.clear()
        self.local_image.clear()
        self.local_outline.setVisible(False)
        self.paths.clear()
        self.scan_scatter.setData([])
        self.robot.setVisible(False)
        self.robot_marker.setData([])
        self.last_update = ("none", None)

    def fit(self) -> None:
        """Zoom to the observed part of the map and the trajectory; stop following.

        With nothing observed yet, the whole grid is shown.
        """
        self.set_follow(False)
        snap = self._snap
        if snap is None:
            return
        rect = self._observed_rect(snap)
        if rect.width() <= 0 or rect.height() <= 0:
            if snap.pose is None or not snap.pose.is_finite():
                return
            # nothing to frame but the robot: show the sensor's reach around it
            rect = QtCore.QRectF(snap.pose.x_cm - 300.0, snap.pose.y_cm - 300.0, 600.0, 600.0)
        self.view_box.setRange(rect=rect, padding=0.04)

    def set_follow(self, on: bool) -> None:
        """Keep the robot at the centre of the view (the zoom stays as it is)."""
        on = bool(on)
        if on == self._follow:
            return
        self._follow = on
        with QtCore.QSignalBlocker(self.follow_box):
            self.follow_box.setChecked(on)
        if on:
            self._centre_on_robot()
        self.follow_changed.emit(on)

    def set_layer(self, name: str) -> None:
        """Show one of :data:`LAYERS`: ``"global"`` p(occupied), ``"local"`` the
        last scan's evidence over a faded global map, ``"counts"`` observations
        per cell on a log scale.

        Raises
        ------
        ValueError
            For a name not in :data:`LAYERS`.
        """
        if name not in LAYERS:
            raise ValueError(f"unknown map layer {name!r}; choose one of {', '.join(LAYERS)}")
        if name == self._layer:
            return
        self._layer = name
        with QtCore.QSignalBlocker(self.layer_combo):
            self.layer_combo.setCurrentIndex(LAYERS.index(name))
        if name == "counts" and self._snap is not None and self._counts is None:
            self._rebuild_counts(self._snap)
        self._set_layer_visuals()
        self._show_base()
        if self._snap is not None:
            self._update_local(self._snap)
        if self._hover_world is not None:
            self._emit_readout(*self._hover_world)
        self.layer_changed.emit(name)

    def readout_at(self, x_cm: float, y_cm: float) -> dict:
        """The hover read-out for a world point (see the ``hovered`` signal)."""
        out = {"x_cm": float(x_cm), "y_cm": float(y_cm), "row": None, "col": None,
               "inside": False, "p": None, "count": None, "evidence": None,
               "layer": self._layer}
        snap = self._snap
        if snap is None:
            return out
        row, col = snap.cell_of(x_cm, y_cm)
        out["row"], out["col"] = row, col
        h, w = snap.shape
        if 0 <= row < h and 0 <= col < w:
            L = float(snap.log_odds[row, col])
            out["inside"] = True
            out["p"] = 1.0 / (1.0 + math.exp(-max(-40.0, min(40.0, L))))
            out["count"] = int(snap.counts[row, col])
        if snap.local_region is not None and snap.local_log_odds is not None:
            r0, _r1, c0, _c1 = snap.local_region
            lr, lc = row - r0, col - c0
            lh, lw = snap.local_log_odds.shape
            if 0 <= lr < lh and 0 <= lc < lw:
                out["evidence"] = float(snap.local_log_odds[lr, lc])
        return out

    def world_to_scene(self, x_cm: float, y_cm: float) -> QtCore.QPointF:
        """Scene position of a world point (for tests and overlays)."""
        return self.view_box.mapViewToScene(QtCore.QPointF(x_cm, y_cm))

    def world_to_widget(self, x_cm: float, y_cm: float) -> QtCore.QPoint:
        """Position of a world point in this widget's pixel coordinates."""
        scene = self.world_to_scene(x_cm, y_cm)
        vp = self.graphics.mapFromScene(scene)
        return self.graphics.viewport().mapTo(self, vp)

    # -- map colouring -------------------------------------------------------

    def _base(self) -> PooledImage | None:
        return self._counts if self._layer == "counts" else self._global

    def _rebuild(self, snap: MapSnapshot, key) -> None:
        self._grid_key = key
        self._observed = observed_box(snap.counts)
        self._global = PooledImage(colormaps.probability_index(snap.log_odds, snap.counts),
                                   colormaps.PROBABILITY_PACKED, "occupancy")
        self._counts = None
        if self._layer == "counts":
            self._rebuild_counts(snap)
        self._show_base(force=True)

    def _rebuild_counts(self, snap: MapSnapshot) -> None:
        self._counts_max = int(snap.counts.max()) if snap.counts.size else 0
        self._counts_top = colormaps.counts_top_decades(self._counts_max)
        self._counts = PooledImage(colormaps.counts_index(snap.counts, self._counts_top),
                                   colormaps.COUNTS_PACKED, "max")
        self._set_layer_visuals()

    def _display_level(self, base: PooledImage) -> int:
        """The level to draw: the finest whose pixels are no smaller than the screen's.

        Then no cell is skipped by the nearest-pixel sampling of the painter.
        """
        px = self._pixels_per_cm()
        if px is None or self._grid_key is None:
            return 0
        cells_per_px = 1.0 / (px * self.devicePixelRatioF() * self._grid_key[1])
        if cells_per_px <= 1.0:
            return 0
        return min(int(math.ceil(math.log2(cells_per_px) - 1e-9)), base.max_level())

    def _show_base(self, force: bool = False) -> None:
        """Hand the right level of the base layer to the image item (or repaint it)."""
        base = self._base()
        if base is None or 0 in base.shape:
            self._shown = None
            self.image.clear()
            return
        level = self._display_level(base)
        packed = base.packed(level)
        if not force and self._shown is not None and self._shown[0] is packed:
            self.image.updateImage()  # the same buffer, changed in place
            return
        self._shown = (packed, level)
        self.image.setImage(colormaps.unpack(packed), autoLevels=False)
        f = 2 ** level  # a level-k pixel covers 2**k x 2**k cells from the grid's corner
        self.image.setRect(grid_rect((packed.shape[0] * f, packed.shape[1] * f), *self._grid_key[1:]))

    def _grow(self, prev: MapSnapshot, snap: MapSnapshot, key, shift) -> tuple | None:
        """Take over the old colours into a grown grid; colour what is new.

        Returns the recoloured box inside the old grid's area (None if none).
        """
        d_row, d_col = shift
        ph, pw = prev.shape
        h, w = snap.shape
        inner = np.s_[d_row:d_row + ph, d_col:d_col + pw]
        box = diff_box(snap.log_odds[inner], snap.counts[inner], prev.log_odds, prev.counts)
        margins = [(0, d_row, 0, w), (d_row + ph, h, 0, w),
                   (d_row, d_row + ph, 0, d_col), (d_row, d_row + ph, d_col + pw, w)]
        if box is not None:
            box = (box[0] + d_row, box[1] + d_row, box[2] + d_col, box[3] + d_col)
        redo = [m for m in margins + [box] if m is not None and m[0] < m[1] and m[2] < m[3]]

        self._grid_key = key
        self._observed = observed_box(snap.counts)  # growth is rare: count afresh
        self._global = self._global.embed(
            (h, w), shift, redo, lambda r0, r1, c0, c1: colormaps.probability_index(
                snap.log_odds[r0:r1, c0:c1], snap.counts[r0:r1, c0:c1]))
        if self._counts is not None:
            top = self._counts_top
            new_max = max([self._counts_max] + [int(snap.counts[r0:r1, c0:c1].max())
                                                for r0, r1, c0, c1 in redo])
            if new_max > 10 ** top:
                self._rebuild_counts(snap)
            else:
                self._counts_max = new_max
                self._counts = self._counts.embed(
                    (h, w), shift, redo, lambda r0, r1, c0, c1: colormaps.counts_index(
                        snap.counts[r0:r1, c0:c1], top))
        self._show_base(force=True)
        return box

    def _redraw_region(self, snap: MapSnapshot, region) -> None:
        r0, r1, c0, c1 = region
        L = snap.log_odds[r0:r1, c0:c1]
        n = snap.counts[r0:r1, c0:c1]
        self._global.set_region(region, colormaps.probability_index(L, n))
        # counts only grow within a grid, so the observed box only widens
        self._observed = union_box(self._observed, observed_box(n, r0, c0))
        force = False
        if self._counts is not None:
            region_max = int(n.max())
            if region_max > 10 ** self._counts_top:
                self._rebuild_counts(snap)  # the log scale gains a decade
                force = True
            else:
                self._counts_max = max(self._counts_max, region_max)
                self._counts.set_region(region, colormaps.counts_index(n, self._counts_top))
        self._show_base(force=force)

    def _update_local(self, snap: MapSnapshot) -> None:
        show = (self._layer == "local" and snap.local_region is not None
                and snap.local_log_odds is not None and snap.local_log_odds.size > 0)
        self.local_image.setVisible(show)
        self.local_outline.setVisible(show)
        if not show:
            return
        r0, _r1, c0, _c1 = snap.local_region
        rgba = colormaps.unpack(colormaps.evidence_packed(snap.local_log_odds))
        self.local_image.setImage(rgba, autoLevels=False)
        rect = grid_rect(snap.local_log_odds.shape, snap.cell_cm, snap.x0_cm, snap.y0_cm,
                          row0=r0, col0=c0)
        self.local_image.setRect(rect)
        self.local_outline.setRect(rect.normalized())

    def _set_layer_visuals(self) -> None:
        cb = self.color_bar
        axis = cb.axis
        if self._layer == "counts":
            top = self._counts_top
            cb.setColorMap(colormaps.counts_colormap())
            cb.setLevels((0.0, float(top)))
            axis.setTicks([[(float(k), f"{10 ** k:d}") for k in range(top + 1)], []])
            cb.getAxis("left").setLabel("observations (log scale)")
        elif self._layer == "local":
            cb.setColorMap(colormaps.evidence_colormap())
            cb.setLevels((-1.0, 1.0))
            axis.setTicks([colormaps.EVIDENCE_TICKS, []])  # asinh scale: label real values
            cb.getAxis("left").setLabel("last scan's evidence (log-odds)")
        else:
            cb.setColorMap(colormaps.probability_colormap())
            cb.setLevels((0.0, 1.0))
            axis.setTicks([[(0.0, "0 free"), (0.5, "0.5 unknown"), (1.0, "1 occupied")],
                           [(v, f"{v:g}") for v in (0.1, 0.2, 0.3, 0.4, 0.6, 0.7, 0.8, 0.9)]])
            cb.getAxis("left").setLabel("p(occupied)")
        self.image.setOpacity(_UNDERLAY_OPACITY if self._layer == "local" else 1.0)
        if self._layer == "local":
            # hollow, so the evidence of the hit cells shows through
            self.scan_scatter.setPen(pg.mkPen(*_SCAN_BRUSH[:3], 255, width=1.2))
            self.scan_scatter.setBrush(pg.mkBrush(None))
        else:
            self.scan_scatter.setPen(pg.mkPen(255, 255, 255, 160, width=0.8))
            self.scan_scatter.setBrush(pg.mkBrush(*_SCAN_BRUSH))

    # -- overlays ------------------------------------------------------------

    def _update_overlays(self, snap: MapSnapshot) -> None:
        self._draw_trajectory()
        pts = points_of(snap.scan_points)
        if len(pts) > 0:
            self.scan_scatter.setData(pos=pts[np.all(np.isfinite(pts), axis=1)])
        else:
            self.scan_scatter.setData([])
        pose = snap.pose
        if pose is not None and pose.is_finite():
            self.robot.set_pose(pose.x_cm, pose.y_cm, pose.theta_rad)
            self.robot.setVisible(True)
        else:
            self.robot.setVisible(False)
        self._update_robot_marker()

    def _draw_trajectory(self) -> None:
        px = self._pixels_per_cm()
        self.paths.draw(*PathsLayer.paths_of(self._snap), self.view_box.viewRect() if px else None, px)

    def _update_robot_marker(self) -> None:
        pose = self._snap.pose if self._snap is not None else None
        px_per_cm = self._pixels_per_cm()
        show = (pose is not None and pose.is_finite() and self.robot.isVisible()
                and (px_per_cm is None or px_per_cm * self.robot.length_cm < _ROBOT_MIN_PX))
        key = (pose.x_cm, pose.y_cm, arrow_symbol(pose.theta_rad)) if show else None
        if key == self._marker_key:
            return  # unchanged: setData would rebuild the item for nothing
        self._marker_key = key
        if key is None:
            self.robot_marker.setData([])
        else:
            self.robot_marker.setData(pos=[key[:2]], symbol=key[2])

    def _pixels_per_cm(self) -> float | None:
        vr = self.view_box.viewRect()
        width_px = self.view_box.width()
        if vr.width() <= 0 or width_px <= 0:
            return None
        return width_px / vr.width()

    def _observed_rect(self, snap: MapSnapshot) -> QtCore.QRectF:
        box = self._observed if snap is self._snap else observed_box(snap.counts)
        if box is not None:
            r0, r1, c0, c1 = box
            rect = grid_rect((r1 - r0, c1 - c0), snap.cell_cm, snap.x0_cm, snap.y0_cm,
                              row0=r0, col0=c0).normalized()
        else:
            rect = grid_rect(snap.shape, snap.cell_cm, snap.x0_cm, snap.y0_cm).normalized()
            return rect
        extra = [t[np.all(np.isfinite(t), axis=1)] for t in PathsLayer.paths_of(snap)]
        extra = [t for t in extra if len(t)]
        if snap.pose is not None and snap.pose.is_finite():
            extra.append(np.array([[snap.pose.x_cm, snap.pose.y_cm]]))
        if extra:
            pts = np.concatenate(extra)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            rect = rect.united(QtCore.QRectF(lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]))
        return rect

    def _centre_on_robot(self) -> None:
        snap = self._snap
        if snap is None or snap.pose is None or not snap.pose.is_finite():
            return
        centre = self.view_box.viewRect().center()
        dx = snap.pose.x_cm - centre.x()
        dy = snap.pose.y_cm - centre.y()
        if dx or dy:
            self.view_box.translateBy(x=dx, y=dy)

    def _on_user_pan(self) -> None:
        if self._follow:
            self.set_follow(False)

    def _on_range_changed(self, *_args) -> None:
        self._update_robot_marker()
        self._draw_trajectory()  # its thinning depends on the zoom
        base = self._base()
        if base is not None and self._shown is not None and self._display_level(base) != self._shown[1]:
            self._show_base()  # zoomed across a level: draw the pooled image that fits

    # -- hover read-out ------------------------------------------------------

    def _on_mouse_moved(self, scene_pos) -> None:
        if self._snap is None or not self.view_box.sceneBoundingRect().contains(scene_pos):
            self._clear_hover()
            return
        p = self.view_box.mapSceneToView(scene_pos)
        self._hover_world = (p.x(), p.y())
        self._emit_readout(p.x(), p.y())

    def _emit_readout(self, x_cm: float, y_cm: float) -> None:
        info = self.readout_at(x_cm, y_cm)
        self.readout.show_info(info, self._plot_area(), self._hover_pixel())
        self.hovered.emit(info)

    def _plot_area(self) -> QtCore.QRect:
        """The view box in the graphics view's pixels (where the read-out goes)."""
        box = self.view_box.sceneBoundingRect()
        return QtCore.QRect(self.graphics.mapFromScene(box.topLeft()),
                            self.graphics.mapFromScene(box.bottomRight()))

    def _hover_pixel(self) -> QtCore.QPoint | None:
        if self._hover_world is None:
            return None
        return self.graphics.mapFromScene(self.world_to_scene(*self._hover_world))

    def _clear_hover(self) -> None:
        self._hover_world = None
        self.readout.hide()

    def _place_readout(self, *_args) -> None:
        if self.readout.isVisible() and self._hover_world is not None:
            # a new width may take other lines
            self.readout.show_info(self.readout_at(*self._hover_world), self._plot_area(),
                                   self._hover_pixel())

    def eventFilter(self, obj, event) -> bool:
        if obj is self.graphics.viewport():
            kind = event.type()
            if kind == QtCore.QEvent.Type.MouseMove:
                self._on_mouse_moved(self.graphics.mapToScene(event.position().toPoint()))
            elif kind == QtCore.QEvent.Type.Leave:
                self._clear_hover()
        return super().eventFilter(obj, event)
