"""The calibration's figures as widgets, for the wizard and for a saved file.

:class:`CharacteristicsPanel` shows Fig. 3 of the paper (a, b, c) for a
calibration table, with the fitted coefficients of eq. 1 beside the paper's;
:class:`CorrectionPanel` shows Fig. 6 with the RMS and maximum error before
and after correction; :class:`CalibrationViewer` is a dialog that shows both
for a saved calibration file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QCheckBox, QComboBox, QDialog, QDialogButtonBox, QGridLayout, QHBoxLayout, QLabel,
    QTabWidget, QVBoxLayout, QWidget,
)

from irmap_gui.core.calibration import Calibration, CalibrationTable, error_stats
from irmap_gui.core.corrector import PAPER_CORRECTOR
from irmap_gui.core.spec import SIGMA_PAPER, sigma_cm
from irmap_gui.ui.calibration_plots import (
    CorrectionPlot, DistributionPlot, LossCurvePlot, MeanReadingPlot, SigmaPlot, fill_table,
    format_coefficient, table_widget,
)

#: The paper shows the distribution at 200 cm (Fig. 3(b)).
PAPER_DISTRIBUTION_CM = 200.0


_BOX_COLOURS = {
    "error": ("#fdecea", "#b3261e"),
    "warning": ("#fff4e0", "#8a5300"),
    "ok": ("#e8f5e9", "#1b5e20"),
    "note": ("#eef3fb", "#1d3a6e"),
}


def box_style(kind: str) -> str:
    """Style sheet of a message box: ``error``, ``warning``, ``ok`` or ``note``."""
    bg, fg = _BOX_COLOURS[kind]
    return (f"QLabel {{ background: {bg}; color: {fg}; border: 1px solid {fg}; "
            "border-radius: 4px; padding: 6px; }")


def message_box(kind: str) -> QLabel:
    """A word-wrapped label styled as an error, a warning or a note; hidden when empty."""
    label = QLabel()
    label.setWordWrap(True)
    label.setTextFormat(Qt.TextFormat.RichText)
    label.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
    label.setStyleSheet(box_style(kind))
    label.setObjectName(f"{kind}_box")
    label.setVisible(False)
    return label


def show_message(label: QLabel, text: str | None) -> None:
    label.setText(text or "")
    label.setVisible(bool(text))


def nearest_index(values, target: float) -> int:
    v = np.asarray(values, float)
    return int(np.argmin(np.abs(v - target))) if v.size else -1


class CharacteristicsPanel(QWidget):
    """Fig. 3(a), 3(b) with a station chooser, 3(c) and the coefficients of eq. 1.

    Signals
    -------
    leave_out_changed(float, bool)
        The user ticked or unticked "leave this station out" for the station
        at this true distance (cm). Only with ``editable``.
    """

    leave_out_changed = Signal(float, bool)

    def __init__(self, parent=None, *, editable: bool = False):
        super().__init__(parent)
        self.fig3a = MeanReadingPlot()
        self.fig3b = DistributionPlot(title="Fig. 3(b)  Distribution of the readings")
        self.fig3c = SigmaPlot()
        self.station_box = QComboBox()
        self.station_box.setObjectName("distribution_station")
        self.station_box.setSizeAdjustPolicy(QComboBox.SizeAdjustPolicy.AdjustToContents)
        self.station_box.currentIndexChanged.connect(self._draw_distribution)
        self.leave_out = QCheckBox("Leave this station out of the fit")
        self.leave_out.setObjectName("leave_out")
        self.leave_out.setVisible(editable)
        self.leave_out.toggled.connect(self._on_leave_out)
        self.coeff_table = table_widget(["eq. (1)", "fitted", "paper"], [])
        self.coeff_table.setObjectName("coefficients")
        self.coeff_note = QLabel()
        self.coeff_note.setWordWrap(True)

        chooser = QHBoxLayout()
        chooser.addWidget(QLabel("Station:"))
        chooser.addWidget(self.station_box, 1)
        chooser.addWidget(self.leave_out)
        right_top = QVBoxLayout()
        right_top.addLayout(chooser)
        right_top.addWidget(self.fig3b, 1)
        coeffs = QVBoxLayout()
        title = QLabel("<b>σ(d) = a d² + b d + c</b> (d in cm)")
        coeffs.addWidget(title)
        coeffs.addWidget(self.coeff_table)
        coeffs.addWidget(self.coeff_note)
        coeffs.addStretch(1)

        grid = QGridLayout(self)
        grid.setContentsMargins(0, 0, 0, 0)
        grid.addWidget(self.fig3a, 0, 0)
        grid.addLayout(right_top, 0, 1)
        grid.addWidget(self.fig3c, 1, 0)
        grid.addLayout(coeffs, 1, 1)
        grid.setColumnStretch(0, 1)
        grid.setColumnStretch(1, 1)

        self._true_cm = np.zeros(0)
        self._means = np.zeros(0)
        self._stds = np.zeros(0)
        self._readings: list | None = None
        self._left_out: set = set()

    def set_data(self, true_cm, means_cm, stds_cm, readings=None, coeffs=None,
                 left_out=()) -> None:
        """Show stations and the fit.

        Parameters
        ----------
        true_cm, means_cm, stds_cm : (N,) array_like
            Every station that can be chosen (left-out ones included), sorted.
        readings : list of N (K_i,) ndarray, optional
            Raw readings per station, for the histogram of 3(b).
        coeffs : (a, b, c) or None
            The fitted eq. 1, None when it could not be fitted.
        left_out : iterable of float
            True distances of the stations left out of the fit; drawn in
            3(b) only.
        """
        self._true_cm = np.asarray(true_cm, float)
        self._means = np.asarray(means_cm, float)
        self._stds = np.asarray(stds_cm, float)
        self._readings = list(readings) if readings is not None else None
        self._left_out = {float(d) for d in left_out}
        used = np.array([d not in self._left_out for d in self._true_cm], bool)
        self.fig3a.set_data(self._true_cm[used], self._means[used], self._stds[used])
        self.fig3c.set_data(self._means[used], self._stds[used], coeffs)
        rows = []
        for name, i in (("a (1/cm)", 0), ("b", 1), ("c (cm)", 2)):
            fitted = "—" if coeffs is None else format_coefficient(coeffs[i])
            rows.append([name, fitted, format_coefficient(SIGMA_PAPER[i])])
        if coeffs is not None:
            for d in (10.0, 100.0, 200.0, 300.0):
                rows.append([f"σ at {d:g} cm", f"{float(sigma_cm(d, coeffs)):.2f} cm",
                             f"{float(sigma_cm(d, SIGMA_PAPER)):.2f} cm"])
        fill_table(self.coeff_table, rows)
        n = int(used.sum())
        if coeffs is None:
            self.coeff_note.setText("Not fitted: eq. (1) needs at least 3 stations.")
        else:
            resid = self._stds[used] - sigma_cm(self._means[used], coeffs)
            self.coeff_note.setText(
                f"Least squares over {n} stations; residual RMS "
                f"{float(np.sqrt(np.mean(resid ** 2))):.3f} cm.")
        # keep the chosen station when redrawing; start at the paper's 200 cm
        previous = self.station_box.currentData()
        self.station_box.blockSignals(True)
        self.station_box.clear()
        for d, m, s in zip(self._true_cm, self._means, self._stds):
            mark = "  (left out)" if d in self._left_out else ""
            self.station_box.addItem(f"{d:g} cm: mean {m:.1f} cm, std {s:.2f} cm{mark}", float(d))
        target = previous if previous is not None else PAPER_DISTRIBUTION_CM
        i = nearest_index(self._true_cm, target)
        if i >= 0:
            self.station_box.setCurrentIndex(i)
        self.station_box.blockSignals(False)
        self._draw_distribution()

    def choose_station(self, true_cm: float) -> None:
        """Show the distribution of the station nearest to ``true_cm`` in 3(b)."""
        i = nearest_index(self._true_cm, true_cm)
        if i >= 0:
            self.station_box.setCurrentIndex(i)

    def _draw_distribution(self, *_):
        i = self.station_box.currentIndex()
        if i < 0 or i >= self._true_cm.size:
            self.fig3b.set_readings([])
            return
        d = float(self._true_cm[i])
        readings = self._readings[i] if self._readings is not None else []
        self.fig3b.getPlotItem().setTitle(
            f"Fig. 3(b)  Distribution of the readings at {d:g} cm", color="#202020", size="11pt")
        self.fig3b.set_readings(readings, true_cm=d, mean_cm=float(self._means[i]),
                                std_cm=float(self._stds[i]))
        self.leave_out.blockSignals(True)
        self.leave_out.setChecked(d in self._left_out)
        self.leave_out.blockSignals(False)

    def _on_leave_out(self, checked: bool) -> None:
        i = self.station_box.currentIndex()
        if 0 <= i < self._true_cm.size:
            self.leave_out_changed.emit(float(self._true_cm[i]), bool(checked))


class CorrectionPanel(QWidget):
    """Fig. 6 and the error table: raw readings, the trained network, the paper's."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.fig6 = CorrectionPlot()
        self.errors = table_widget(["error of the station means", "RMS", "max"], [])
        self.errors.setObjectName("error_table")
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.fig6, 1)
        layout.addWidget(self.errors)

    def set_data(self, table: CalibrationTable, corrector=None,
                 holdout: CalibrationTable | None = None) -> dict | None:
        """Draw Fig. 6 and fill the error table.

        Parameters
        ----------
        table : CalibrationTable
            The stations the network was trained on.
        corrector : Corrector, optional
            The trained network (None while training runs).
        holdout : CalibrationTable, optional
            Stations the network was not trained on, drawn and tabled apart.

        Returns
        -------
        dict or None
            :func:`~irmap_gui.core.calibration.error_stats` of ``corrector``
            on ``table``.
        """
        corrected = None if corrector is None else corrector.correct_cm(table.means_cm)
        self.fig6.set_data(table.distances_cm, table.means_cm, corrected)
        have_holdout = holdout is not None and len(holdout) > 0 and corrector is not None
        self.fig6.set_held_out(holdout.distances_cm if have_holdout else None,
                               corrector.correct_cm(holdout.means_cm) if have_holdout else None)
        where = "trained stations" if have_holdout else "at the stations"

        def row(label, errors):
            return [label, f"{np.sqrt(np.mean(errors ** 2)):.2f} cm",
                    f"{np.max(np.abs(errors)):.2f} cm"]

        rows = [row(f"{where}, before: raw reading", table.means_cm - table.distances_cm)]
        stats = None
        if corrector is not None:
            stats = error_stats(corrector, table)
            rows.append(row(f"{where}, after: this calibration's network",
                            corrected - table.distances_cm))
        if have_holdout:
            rows.append(row("not trained on, before: raw reading",
                            holdout.means_cm - holdout.distances_cm))
            rows.append(row("not trained on, after: this calibration's network",
                            corrector.correct_cm(holdout.means_cm) - holdout.distances_cm))
        rows.append(row("for comparison: the paper's network, eq. (2)",
                        PAPER_CORRECTOR.correct_cm(table.means_cm) - table.distances_cm))
        fill_table(self.errors, rows)
        return stats


class CalibrationViewer(QDialog):
    """A saved calibration's figures again: Fig. 3(a)-(c), Fig. 6 and its details.

    Parameters
    ----------
    calibration : Calibration
    path : str or Path, optional
        The file it came from (shown in the title).
    """

    def __init__(self, calibration: Calibration, parent=None, *, path=None):
        super().__init__(parent)
        self.calibration = calibration
        name = Path(path).name if path else "calibration"
        self.setWindowTitle(f"Calibration — {name}")
        t = calibration.table
        self.characteristics = CharacteristicsPanel()
        self.characteristics.set_data(t.distances_cm, t.means_cm, t.stds_cm,
                                      readings=calibration.readings_cm,
                                      coeffs=calibration.sigma_coeffs)
        self.correction = CorrectionPanel()
        self.correction.set_data(t, calibration.corrector, holdout=_holdout(calibration))
        self.loss = LossCurvePlot()
        training = (calibration.meta or {}).get("training") or {}
        history = training.get("history_mse_m2")
        if isinstance(history, list):
            self.loss.set_history([v if isinstance(v, (int, float)) else np.nan for v in history])
        tabs = QTabWidget()
        tabs.addTab(self.characteristics, "Sensor characteristics (Fig. 3)")
        tabs.addTab(self.correction, "Correction (Fig. 6)")
        tabs.addTab(self.loss, "Training")
        self.tabs = tabs
        self.details = QLabel(describe_calibration(calibration, path))
        self.details.setWordWrap(True)
        self.details.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addWidget(self.details)
        layout.addWidget(tabs, 1)
        layout.addWidget(buttons)
        self.resize(1100, 780)

    @classmethod
    def from_file(cls, path, parent=None) -> "CalibrationViewer":
        """Open a calibration file; raises FormatError naming the file and field."""
        return cls(Calibration.load(path), parent, path=path)


def _holdout(cal: Calibration) -> CalibrationTable | None:
    """The stations a calibration was checked on, or None (a damaged entry is ignored)."""
    try:
        return cal.holdout_table()
    except (TypeError, ValueError):
        return None


def describe_calibration(cal: Calibration, path=None) -> str:
    """A few lines of rich text: where from, when, how many stations, training."""
    meta = cal.meta or {}
    t = cal.table
    parts = []
    if path:
        parts.append(f"<b>{Path(path).name}</b> ({Path(path).parent})")
    created = meta.get("created")
    if created:
        parts.append(f"made {created}")
    parts.append(f"{len(t)} stations, {t.distances_cm[0]:g}–{t.distances_cm[-1]:g} cm, "
                 f"{int(np.median(t.counts))} readings each (median)")
    beams = meta.get("beams", "centre")
    parts.append("centre beam" if beams == "centre" else f"mean of beams {beams}")
    training = meta.get("training") or {}
    if training:
        conv = "converged" if training.get("converged") else "did not converge"
        rms = training.get("rms_m")
        rms_txt = f", RMS {rms * 1000:.2f} mm" if isinstance(rms, (int, float)) else ""
        parts.append(f"training {conv}{rms_txt}")
    src = meta.get("source_log")
    if src:
        parts.append(f"recorded in {src}")
    return " · ".join(parts)
