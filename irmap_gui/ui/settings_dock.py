"""The mapper settings panel: α, R_max, clamp, grid, method, poses, mounting, calibration.

Every change is validated by :meth:`MapperSettings.validate` and, after a
short pause in typing, sent to the worker, which re-maps the whole loaded log
at once, so a user can tune while looking at the map.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QCheckBox, QComboBox, QDoubleSpinBox, QFileDialog, QFormLayout, QGroupBox, QHBoxLayout, QLabel,
    QPushButton, QSizePolicy, QStyle, QToolButton, QVBoxLayout, QWidget,
)

from irmap_gui.core.settings import (
    CORRECTION_LABELS, MAPPING_LABELS, POSE_LABELS, MapperSettings, SettingsError,
)
from irmap_gui.core.spec import PB9_01, MountPose


def settings_to_dict(settings) -> dict:
    """Plain JSON values of a MapperSettings."""
    return settings.to_dict()


def settings_from_dict(d: dict, base=None):
    """A MapperSettings from saved values; anything unusable gives the defaults."""
    if not d:
        return base if base is not None else MapperSettings()
    try:
        return MapperSettings.from_dict(d)
    except SettingsError:
        return base if base is not None else MapperSettings()


def _describe(spec) -> str:
    a = [math.degrees(float(v)) for v in spec.beam_angles_rad[[0, -1]]]
    return (f"{spec.model} ({spec.name}): {spec.n_beams} beams, {a[0]:+.1f}° … {a[1]:+.1f}°, "
            f"{spec.min_range_cm:g}–{spec.max_range_cm:g} cm")


def _shows(spin: QDoubleSpinBox, value: float) -> bool:
    """Does the spin box show ``value`` (to its decimals)?"""
    return abs(spin.value() - round(float(value), spin.decimals())) < 0.5 * 10 ** -spin.decimals()


class SettingsPanel(QWidget):
    """Edit the mapper settings and the calibration in use.

    Parameters
    ----------
    settings : MapperSettings or None
        Initial values (the defaults when None).
    file_dialog : callable (parent, caption, folder, filter) -> str, or None
        Asks for a calibration file (``QFileDialog.getOpenFileName`` by
        default); tests pass their own.

    Signals
    -------
    settings_changed(object, object, object)
        A valid MapperSettings, the corrector to use and the SensorSpec (with
        the calibration's sigma coefficients), after edits settle.
    calibration_loaded(str)
        Path of a calibration file now in use ("" for the paper's network).
    error_occurred(str)
    """

    settings_changed = Signal(object, object, object)
    calibration_loaded = Signal(str)
    figures_requested = Signal()
    error_occurred = Signal(str)

    def __init__(self, parent=None, settings=None, *, file_dialog=None, debounce_ms: int = 350):
        super().__init__(parent)
        from irmap_gui.core.corrector import PAPER_CORRECTOR

        self._defaults = MapperSettings()
        self._settings = settings if settings is not None else self._defaults
        self._file_dialog = file_dialog
        self._corrector = PAPER_CORRECTOR
        self._calibration = None
        self._calibration_path = ""
        #: the sensor profile in use (docs/sensors.md)
        self.sensor = PB9_01
        # the scanner of the log or link being mapped when it is not the dock's own
        # (a URG, a CARMEN log): its mounting is what the mounting fields show
        self._active = None
        self.sensor_label = QLabel()
        self.sensor_label.setWordWrap(True)
        self.sensor_label.setToolTip("The sensor profile the mapper takes: beams, range limits, σ(d)")
        self.set_sensor(PB9_01)
        self._last_folder = str(Path.home())
        self._debounce = QTimer(self)
        self._debounce.setSingleShot(True)
        self._debounce.setInterval(int(debounce_ms))
        self._debounce.timeout.connect(self._emit_now)

        def dspin(lo, hi, step, decimals, suffix, tip):
            w = QDoubleSpinBox()
            w.setRange(lo, hi)
            w.setSingleStep(step)
            w.setDecimals(decimals)
            w.setSuffix(suffix)
            w.setToolTip(tip)
            w.setKeyboardTracking(False)
            w.setAccelerated(True)
            return w

        self.alpha = dspin(0.0, 0.99, 0.01, 3, "", "α of eq. 10: the chance that an empty cell "
                           "stops the beam (a false return), relative to p_det; 0 ≤ α < 1")
        self.r_max = dspin(20.0, 1000.0, 10.0, 0, " cm", "R_max of eq. 9: p_det = 1 − (r/R_max)²; "
                           "readings at or beyond it count as no return")
        self.clamp_lo = dspin(-50.0, -0.01, 0.1, 2, "", "Lowest log-odds a cell can reach (free); "
                              "a bound keeps the map able to change its mind")
        self.clamp_hi = dspin(0.01, 50.0, 0.1, 2, "", "Highest log-odds a cell can reach (occupied)")
        self.cell = dspin(1.0, 50.0, 1.0, 1, " cm", "Cell size (the paper: 5 cm)")
        self.size = dspin(100.0, 20000.0, 50.0, 0, " cm", "Initial map size (the paper: 1750 cm; "
                          "the grid grows when scans reach its edge)")
        self.mapping = QComboBox()
        for k, v in MAPPING_LABELS.items():
            self.mapping.addItem(v, k)
        self.mapping.setToolTip("How readings become map evidence")
        self.correction = QComboBox()
        for k, v in CORRECTION_LABELS.items():
            self.correction.addItem(v, k)
        self.correction.setToolTip("Correct the scanner's nonlinearity with the NN, or use raw readings")
        self.pose = QComboBox()
        for k, v in POSE_LABELS.items():
            self.pose.addItem(v, k)
            self.pose.setItemData(self.pose.count() - 1, v, Qt.ItemDataRole.ToolTipRole)
        # the labels are long: the dock keeps its width, the popup shows them whole
        self.pose.setSizeAdjustPolicy(QComboBox.SizeAdjustPolicy.AdjustToMinimumContentsLengthWithIcon)
        self.pose.setMinimumContentsLength(18)
        self.pose.view().setMinimumWidth(self.pose.view().sizeHintForColumn(0) + 24)
        self.pose.setToolTip("Where each scan's pose comes from: the odometry, or corrected by matching "
                             "the scan against the map (and closing loops); docs/pose.md")
        self.deskew = QCheckBox("Deskew the sweep")
        self.deskew.setToolTip("Map every beam from the sensor's pose at its own moment of the sweep "
                               "(the scanner turns with the robot while it sweeps); docs/mapping.md, Deskew")
        self.mount_x = dspin(-200.0, 200.0, 1.0, 1, " cm", "Sensor position ahead of the robot's centre")
        self.mount_y = dspin(-200.0, 200.0, 1.0, 1, " cm", "Sensor position left of the robot's centre")
        self.mount_theta = dspin(-180.0, 180.0, 1.0, 1, " °", "Sensor heading relative to the robot")

        self.calibration_label = QLabel()
        self.calibration_label.setWordWrap(True)
        self.load_calibration_button = QPushButton("Load…")
        self.load_calibration_button.setIcon(self.style().standardIcon(QStyle.StandardPixmap.SP_DialogOpenButton))
        self.load_calibration_button.setToolTip("Use a calibration file (its corrector and σ coefficients)")
        self.load_calibration_button.clicked.connect(self._ask_calibration)
        self.figures_button = QToolButton()
        self.figures_button.setText("Figures…")
        self.figures_button.setToolTip("Show the calibration's figures: the sensor characteristics "
                                       "(Fig. 3) and the correction (Fig. 6)")
        self.figures_button.clicked.connect(self.figures_requested.emit)
        self.paper_button = QToolButton()
        self.paper_button.setText("Paper")
        self.paper_button.setToolTip("Use the paper's published network and eq. 1")
        self.paper_button.clicked.connect(self.use_paper_calibration)
        self.reset_button = QPushButton("Defaults")
        self.reset_button.setToolTip("Back to the paper's settings")
        self.reset_button.clicked.connect(lambda: self.set_settings(self._defaults, emit=True))
        self.status_label = QLabel()
        self.status_label.setWordWrap(True)

        model = QGroupBox("Sensor model")
        f = QFormLayout(model)
        f.addRow("Mapping", self.mapping)
        f.addRow("Correction", self.correction)
        f.addRow("α (false return)", self.alpha)
        f.addRow("R_max", self.r_max)
        f.addRow("Clamp low", self.clamp_lo)
        f.addRow("Clamp high", self.clamp_hi)
        grid = QGroupBox("Grid")
        f = QFormLayout(grid)
        f.addRow("Cell", self.cell)
        f.addRow("Map size", self.size)
        poses = QGroupBox("Poses")
        f = QFormLayout(poses)
        f.addRow("Pose", self.pose)
        f.addRow("", self.deskew)
        mount = QGroupBox("Sensor mounting")
        f = QFormLayout(mount)
        f.addRow("Sensor", self.sensor_label)
        f.addRow("x (forward)", self.mount_x)
        f.addRow("y (left)", self.mount_y)
        f.addRow("θ", self.mount_theta)
        cal = QGroupBox("Calibration")
        cl = QVBoxLayout(cal)
        cl.addWidget(self.calibration_label)
        row = QHBoxLayout()
        row.addWidget(self.load_calibration_button)
        row.addWidget(self.figures_button)
        row.addWidget(self.paper_button)
        row.addStretch(1)
        cl.addLayout(row)

        lay = QVBoxLayout(self)
        for g in (model, grid, poses, mount, cal):
            lay.addWidget(g)
        bottom = QHBoxLayout()
        bottom.addWidget(self.status_label, 1)
        bottom.addWidget(self.reset_button)
        lay.addLayout(bottom)
        lay.addStretch(1)
        self.setSizePolicy(QSizePolicy.Policy.Preferred, QSizePolicy.Policy.Maximum)

        self.set_settings(self._settings, emit=False)
        self._show_calibration()
        for w in (self.alpha, self.r_max, self.clamp_lo, self.clamp_hi, self.cell, self.size,
                  self.mount_x, self.mount_y, self.mount_theta):
            w.valueChanged.connect(self._edited)
        for w in (self.mapping, self.correction, self.pose):
            w.currentIndexChanged.connect(self._edited)
        self.deskew.toggled.connect(self._edited)

    # -- values ----------------------------------------------------------
    @property
    def corrector(self):
        return self._corrector

    @property
    def calibration_path(self) -> str:
        return self._calibration_path

    @property
    def calibration(self):
        """The Calibration in use, or None for the paper's network."""
        return self._calibration

    def apply_now(self) -> None:
        """Send the settings (and calibration) now, without waiting for edits to settle."""
        self._debounce.stop()
        self._emit_now()

    def set_sensor(self, spec) -> None:
        """Show (and take) another sensor profile; the mapping settings stay as they are."""
        self.sensor = spec
        self._active = None
        self.sensor_label.setText(_describe(spec))

    def show_log_sensor(self, spec) -> None:
        """Show the scanner an opened log maps with.

        The dock's own profile stays (it is the one for logs that name none
        and for live links): the pipeline keeps a log's scanner for that log.
        """
        own = spec is self.sensor or spec.name == self.sensor.name
        self._active = None if own else spec
        self.sensor_label.setText(_describe(spec) + ("" if own else " · from the log"))
        self._show_mount(self._settings)

    def show_source(self, spec, settings) -> None:
        """Show what a live link maps with: its scanner (a URG's profile, or the dock's own) and
        the settings the pipeline took for it (a URG's raw readings and R_max).

        Only the fields a link decides are taken: an edit of another field
        still waiting to be applied stays.
        """
        cur = self._settings
        for name, widget in (("r_max_cm", self.r_max), ("correction", self.correction)):
            value = getattr(settings, name, None)
            if value is None or value == getattr(cur, name):
                continue
            cur = dataclasses.replace(cur, **{name: value})
            widget.blockSignals(True)
            if name == "correction":
                widget.setCurrentIndex(max(widget.findData(value), 0))
            else:
                widget.setValue(float(value))
            widget.blockSignals(False)
        self._settings = cur
        self.show_log_sensor(spec)
        label = self.sensor_label.text()
        if label.endswith(" · from the log"):
            self.sensor_label.setText(label[:-len(" · from the log")] + " · from the link")

    @property
    def active_sensor(self):
        """The scanner being mapped: the log's or link's own, else the dock's profile."""
        return self._active if self._active is not None else self.sensor

    def _show_mount(self, settings) -> None:
        """The mounting fields show ``settings``' mount, else the active scanner's."""
        mount = getattr(settings, "mount", None) or self.active_sensor.mount
        for w, v in ((self.mount_x, mount.x_cm), (self.mount_y, mount.y_cm),
                     (self.mount_theta, math.degrees(mount.theta_rad))):
            w.blockSignals(True)
            w.setValue(v)
            w.blockSignals(False)

    def spec(self):
        """The sensor spec with the calibration's σ coefficients and the mounting.

        While a log or link maps with a scanner of its own, the fields show
        that scanner's mount (a move of them reaches the mapper through the
        settings' ``mount``) and the dock's profile keeps its own.
        """
        mount = self._mount() if self._active is None else self.sensor.mount
        s = dataclasses.replace(self.sensor, mount=mount)
        return s if self._calibration is None else self._calibration.apply_to(s)

    def _mount(self) -> MountPose:
        return MountPose(self.mount_x.value(), self.mount_y.value(),
                         math.radians(self.mount_theta.value()))

    def _mount_setting(self):
        """None (the active sensor's mounting) unless the user moved it."""
        m = self._mount()
        d = self.active_sensor.mount
        same = (abs(m.x_cm - d.x_cm) < 1e-9 and abs(m.y_cm - d.y_cm) < 1e-9
                and abs(m.theta_rad - d.theta_rad) < 1e-6)
        return None if same else m

    def settings(self):
        """The settings as edited (may be invalid: see :meth:`validated`)."""
        names = {f.name for f in dataclasses.fields(self._settings)}
        kw = {"alpha": self.alpha.value(), "r_max_cm": self.r_max.value(),
              "clamp_logodds": (self.clamp_lo.value(), self.clamp_hi.value()), "cell_cm": self.cell.value(),
              "size_cm": self.size.value(), "mapping": self.mapping.currentData(),
              "correction": self.correction.currentData(), "pose": self.pose.currentData(),
              "deskew": self.deskew.isChecked(), "mount": self._mount_setting()}
        # a field whose widget still shows the current value (as rounded by
        # the spin box) keeps its exact value: the defaults are not multiples
        # of the spin boxes' steps (the clamp is logit(0.12), logit(0.97))
        cur = self._settings
        for k, w in (("alpha", self.alpha), ("r_max_cm", self.r_max), ("cell_cm", self.cell),
                     ("size_cm", self.size)):
            if _shows(w, getattr(cur, k)):
                kw[k] = getattr(cur, k)
        lo, hi = cur.clamp_logodds
        kw["clamp_logodds"] = (lo if _shows(self.clamp_lo, lo) else self.clamp_lo.value(),
                               hi if _shows(self.clamp_hi, hi) else self.clamp_hi.value())
        m = cur.mount if cur.mount is not None else self.active_sensor.mount
        if (_shows(self.mount_x, m.x_cm) and _shows(self.mount_y, m.y_cm)
                and _shows(self.mount_theta, math.degrees(m.theta_rad))):
            kw["mount"] = cur.mount
        return dataclasses.replace(self._settings, **{k: v for k, v in kw.items() if k in names})

    def validated(self):
        """(settings, None) when valid, else (None, message)."""
        try:
            s = self.settings()
            s.validate()
        except (TypeError, ValueError) as exc:
            return None, str(exc)
        return s, None

    def set_pose(self, pose: str) -> None:
        """Take ``pose`` as the Pose, as if chosen in the panel: applied now, and remembered."""
        s = dataclasses.replace(self.settings(), pose=pose)
        s.validate()
        self.set_settings(s)
        self.apply_now()

    def set_settings(self, settings, emit: bool = False) -> None:
        widgets = (self.alpha, self.r_max, self.clamp_lo, self.clamp_hi, self.cell, self.size, self.mapping,
                   self.correction, self.pose, self.deskew, self.mount_x, self.mount_y, self.mount_theta)
        for w in widgets:
            w.blockSignals(True)
        try:
            self._settings = settings
            self.alpha.setValue(float(getattr(settings, "alpha", 0.0)))
            self.r_max.setValue(float(getattr(settings, "r_max_cm", 300.0)))
            lo, hi = getattr(settings, "clamp_logodds", (-2.0, 3.5))
            self.clamp_lo.setValue(float(lo))
            self.clamp_hi.setValue(float(hi))
            self.cell.setValue(float(getattr(settings, "cell_cm", 5.0)))
            self.size.setValue(float(getattr(settings, "size_cm", 1750.0)))
            self.mapping.setCurrentIndex(max(self.mapping.findData(getattr(settings, "mapping", "bayes")), 0))
            self.correction.setCurrentIndex(max(self.correction.findData(getattr(settings, "correction", "nn")), 0))
            self.pose.setCurrentIndex(max(self.pose.findData(getattr(settings, "pose", "auto")), 0))
            self.deskew.setChecked(bool(getattr(settings, "deskew", False)))
            self._show_mount(settings)
        finally:
            for w in widgets:
                w.blockSignals(False)
        self.status_label.setText("")
        if emit:
            self._edited()

    # -- changes ---------------------------------------------------------
    def _edited(self, *_):
        s, err = self.validated()
        if err:
            self.status_label.setText(f"<span style='color:#c62828'>{err}</span>")
            self._debounce.stop()
            return
        self.status_label.setText("<span style='color:palette(mid)'>re-mapping…</span>")
        self._debounce.start()

    def _emit_now(self) -> None:
        s, err = self.validated()
        if err:
            return
        self._settings = s
        self.settings_changed.emit(s, self._corrector, self.spec())

    def mark_applied(self) -> None:
        """The worker finished re-mapping with these settings."""
        self.status_label.setText("")

    # -- calibration -----------------------------------------------------
    def _ask_calibration(self) -> None:
        ask = self._file_dialog or (lambda parent, caption, folder, filt:
                                    QFileDialog.getOpenFileName(parent, caption, folder, filt)[0])
        path = ask(self, "Load calibration", self._last_folder, "Calibration (*.json);;All files (*)")
        if path:
            self.load_calibration(path)

    def set_calibration(self, calibration, label: str = "") -> None:
        """Use a calibration object (from a session); None for the paper's network."""
        from irmap_gui.core.corrector import PAPER_CORRECTOR

        self._calibration = calibration
        self._corrector = PAPER_CORRECTOR if calibration is None else calibration.corrector
        self._calibration_path = label if calibration is not None and Path(label).is_file() else ""
        self._calibration_label = label
        self._show_calibration()

    def load_calibration(self, path, emit: bool = True) -> bool:
        """Use a calibration file; a bad file is reported and changes nothing."""
        from irmap_gui.core.calibration import Calibration

        try:
            cal = Calibration.load(path)
        except Exception as exc:  # the loader's message names the file and field
            msg = str(exc) if str(path) in str(exc) else f"{path}: {exc}"
            self.error_occurred.emit(f"calibration not loaded: {msg}")
            return False
        self._calibration = cal
        self._corrector = cal.corrector
        self._calibration_path = str(path)
        self._last_folder = str(Path(path).parent)
        self._show_calibration()
        self.calibration_loaded.emit(str(path))
        if emit:
            self._edited()
        return True

    def use_paper_calibration(self) -> None:
        from irmap_gui.core.corrector import PAPER_CORRECTOR

        self._calibration = None
        self._corrector = PAPER_CORRECTOR
        self._calibration_path = ""
        self._show_calibration()
        self.calibration_loaded.emit("")
        self._edited()

    def _show_calibration(self) -> None:
        # the paper's network has no recorded stations to draw
        self.figures_button.setEnabled(self._calibration is not None)
        if self._calibration is None:
            self.calibration_label.setText("Paper's network (eq. 2) and σ (eq. 1)")
            self.calibration_label.setToolTip("")
        else:
            a, b, c = self._calibration.sigma_coeffs
            name = Path(self._calibration_path).name if self._calibration_path \
                else getattr(self, "_calibration_label", "") or "calibration"
            self.calibration_label.setText(f"{name}\nσ(d) = {a:.2e} d² {b:+.2e} d {c:+.3f}")
            self.calibration_label.setToolTip(self._calibration_path)
