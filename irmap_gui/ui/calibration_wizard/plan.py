"""The plan page: the stations, the readings per station and the beams that count."""

from __future__ import annotations

import numpy as np
from PySide6.QtWidgets import (
    QDoubleSpinBox, QFormLayout, QGroupBox, QHBoxLayout, QLabel, QRadioButton, QSpinBox,
    QVBoxLayout, QWizardPage,
)

from irmap_gui.core.calibration import MIN_STATIONS, MIN_VALID_READINGS, CalibrationPlan
from irmap_gui.core.spec import PB9_01
from irmap_gui.errors import UserError
from irmap_gui.ui.calibration_panels import message_box, show_message
from irmap_gui.ui.calibration_sources import format_duration, plan_duration_s

class PlanPage(QWizardPage):
    def __init__(self, wizard):
        super().__init__()
        self.wiz = wizard
        spec = wizard.spec
        self.paper = spec.name == PB9_01.name
        self.setTitle("Plan the stations")
        self.setSubTitle("Where the plate will stand and how many readings to take at each "
                         "station. " + ("The defaults are the paper's." if self.paper else
                                        f"The defaults spread the stations over the {spec.model}'s "
                                        f"range, {spec.min_range_cm:g}–{spec.max_range_cm:g} cm."))
        plan = wizard.initial_plan
        st = plan.stations_cm
        step = (st[1] - st[0]) if len(st) > 1 else 10.0
        top = max(1000.0, float(spec.max_range_cm))
        self.first = self._spin(st[0], "first_cm", top)
        self.last = self._spin(st[-1], "last_cm", top)
        self.step = self._spin(step, "step_cm", top)
        self.step.setMinimum(1.0)
        self.scans = QSpinBox()
        self.scans.setObjectName("scans_per_station")
        self.scans.setRange(MIN_VALID_READINGS, 100000)
        self.scans.setValue(int(plan.scans_per_station))
        self.scans.setSuffix(" scans")
        self.centre = QRadioButton(f"The centre beam only (beam {spec.centre_beam}, straight "
                                   "ahead), as in the paper")
        self.centre.setObjectName("beams_centre")
        self.central = QRadioButton("The mean of the central beams that see the plate:")
        self.central.setObjectName("beams_central")
        self.half_width = QSpinBox()
        self.half_width.setObjectName("beams_half_width")
        self.half_width.setRange(1, 10)
        self.half_width.setValue(2)
        self.half_width.setPrefix("± ")
        self.half_width.setSuffix(" beams")
        if isinstance(plan.beams, str):
            self.centre.setChecked(True)
        else:
            self.central.setChecked(True)
            self.half_width.setValue(max(1, (len(plan.beams) - 1) // 2))
        self.beam_note = QLabel()
        self.beam_note.setObjectName("beam_note")
        self.beam_note.setWordWrap(True)
        beam_note = self.beam_note
        self.summary = QLabel()
        self.summary.setObjectName("plan_summary")
        self.summary.setWordWrap(True)
        self.error = message_box("error")

        for w in (self.first, self.last, self.step, self.scans):
            w.setMinimumWidth(140)
        form = QFormLayout()
        form.setFieldGrowthPolicy(QFormLayout.FieldGrowthPolicy.FieldsStayAtSizeHint)
        form.addRow("First station:", self.first)
        form.addRow("Last station:", self.last)
        form.addRow("Every:", self.step)
        form.addRow("Readings per station:", self.scans)
        beams = QGroupBox("Which beams count")
        bl = QVBoxLayout(beams)
        bl.addWidget(self.centre)
        central_row = QHBoxLayout()
        central_row.addWidget(self.central)
        central_row.addWidget(self.half_width)
        central_row.addStretch(1)
        bl.addLayout(central_row)
        bl.addWidget(beam_note)
        layout = QVBoxLayout(self)
        layout.addLayout(form)
        layout.addWidget(beams)
        layout.addWidget(self.summary)
        layout.addWidget(self.error)
        layout.addStretch(1)
        for w in (self.first, self.last, self.step):
            w.valueChanged.connect(self._update)
        self.scans.valueChanged.connect(self._update)
        self.centre.toggled.connect(self._update)
        self.half_width.valueChanged.connect(self._update)
        self._plan: CalibrationPlan | None = None
        self._update()

    @staticmethod
    def _spin(value: float, name: str, top: float = 1000.0) -> QDoubleSpinBox:
        s = QDoubleSpinBox()
        s.setObjectName(name)
        s.setRange(1.0, top)
        s.setDecimals(1)
        s.setSingleStep(10.0)
        s.setSuffix(" cm")
        s.setValue(float(value))
        return s

    def plan(self) -> CalibrationPlan | None:
        return self._plan

    def _update_beam_note(self, farthest_cm: float) -> None:
        spec = self.wiz.spec
        if self.centre.isChecked():
            self.beam_note.setText(
                "The plate only needs to cover the centre beam: the paper's procedure.")
            return
        h = self.half_width.value()
        # the outermost beam's edge is (h + 1/2) steps off the heading
        half_angle = np.deg2rad((h + 0.5) * spec.angular_step_deg)
        width = 2.0 * farthest_cm * np.tan(half_angle)
        self.beam_note.setText(
            f"Averaging {2 * h + 1} beams lowers the noise of each reading, but only while every "
            f"one of them hits the plate: at {farthest_cm:g} cm the plate must be at least "
            f"<b>{width:.0f} cm wide</b>. A beam that misses it reads the room behind and biases "
            "the mean; beams with no return are left out of the mean.")

    def _update(self, *_):
        first, last, step = self.first.value(), self.last.value(), self.step.value()
        self.half_width.setEnabled(self.central.isChecked())
        self._update_beam_note(last)
        problems = []
        stations = ()
        if last < first:
            problems.append(f"The last station ({last:g} cm) is before the first ({first:g} cm).")
        else:
            n = int(np.floor((last - first) / step + 1e-9)) + 1
            stations = tuple(round(first + i * step, 3) for i in range(n))
        spec = self.wiz.spec
        if stations and (stations[0] < spec.min_range_cm or stations[-1] > spec.max_range_cm):
            problems.append(
                f"The {spec.model} measures {spec.min_range_cm:g}–{spec.max_range_cm:g} cm; stations "
                "outside that range will see no plate.")
        if stations and len(stations) < MIN_STATIONS:
            problems.append(
                f"{len(stations)} station(s) are too few: fitting eq. (1) and training the "
                f"corrector needs at least {MIN_STATIONS} stations spread over the range "
                "(the paper uses 30, every 10 cm from 10 to 300 cm).")
        # a scanner whose straight-ahead beam is not the middle one says which it is
        centre_beam = None if spec.centre_beam == spec.n_beams // 2 else int(spec.centre_beam)
        if self.centre.isChecked():
            beams = "centre"
        else:
            c, h = spec.centre_beam, self.half_width.value()
            beams = tuple(range(c - h, c + h + 1))
        plan = None
        if stations:
            try:
                plan = CalibrationPlan(stations_cm=stations, scans_per_station=self.scans.value(),
                                       beams=beams, centre_beam=centre_beam)
                plan.validate(spec.n_beams)
            except UserError as exc:
                problems.append(str(exc))
                plan = None
        blocking = [p for p in problems if "measures" not in p]
        self._plan = plan if not blocking else None
        show_message(self.error, "<br>".join(problems) if problems else None)
        if plan is not None:
            n = len(plan.stations_cm)
            shown = ", ".join(f"{d:g}" for d in plan.stations_cm[:4])
            if n > 5:
                shown += f", …, {plan.stations_cm[-1]:g}"
            elif n == 5:
                shown += f", {plan.stations_cm[-1]:g}"
            real = plan_duration_s(n, plan.scans_per_station, spec.scan_period_s)
            self.summary.setText(
                f"<b>{n} stations</b> ({shown} cm), {plan.scans_per_station} readings each: "
                f"{n * plan.scans_per_station} readings, {format_duration(real)} of scanning on "
                "the real scanner, plus the time to move the plate.")
        else:
            self.summary.setText("")
        self.completeChanged.emit()

    def isComplete(self) -> bool:
        return self._plan is not None
