"""The introduction page: what the user needs, what happens, how long."""

from __future__ import annotations

import math

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWizardPage

from irmap_gui.core.spec import PB9_01

class IntroPage(QWizardPage):
    def __init__(self, wizard):
        super().__init__()
        spec = wizard.spec
        paper = spec.name == PB9_01.name
        self.setTitle("Calibrate the infrared scanner" if paper else f"Calibrate the {spec.model}")
        self.setSubTitle("Measure how the scanner reads a plate at known distances, then fit the "
                         "random-error model (eq. 1) and train the range corrector (eq. 2).")
        prev = wizard.previous
        if prev is not None:
            n = len(prev.table)
            created = (prev.meta or {}).get("created", "an earlier run")
            in_force = (f"The calibration in force now ({n} stations, made {created}) stays in "
                        "force until you press <b>Finish</b>; cancelling at any point keeps it.")
        else:
            in_force = ("The mapper uses the paper's published corrector until you press "
                        "<b>Finish</b>; cancelling at any point keeps it.")
        plan = wizard.initial_plan
        st = plan.stations_cm
        where = (f"{st[0]:g}, {st[1]:g}, …, {st[-1]:g} cm" if len(st) > 2
                 else ", ".join(f"{d:g}" for d in st) + " cm")
        per_station_s = plan.scans_per_station * spec.scan_period_s
        total_min = len(st) * per_station_s / 60.0
        floor_m = math.ceil(st[-1] / 100.0 - 1e-9)
        beam = "infrared beam" if paper else "beam"
        text = QLabel(
            "<p><b>You need</b></p><ul>"
            "<li>a flat, matt, light-coloured plate, at least 40 × 40 cm (cardboard or foam "
            f"board; not glossy: a shiny plate mirrors the {beam} away);</li>"
            "<li>a tape measure, to set the plate's distance from the front of the scanner;</li>"
            f"<li>the robot standing still, facing the plate square on, with {floor_m} m of clear "
            "floor in front of it.</li></ul>"
            "<p><b>What happens</b></p><ol>"
            f"<li>You place the plate at each station ({where} by default) and press "
            f"<b>Collect</b>; the wizard takes {plan.scans_per_station} readings of the "
            f"{spec.model}'s centre beam (about {per_station_s:.0f} s per station).</li>"
            "<li>It shows the paper's figures for your scanner: mean reading against true "
            "distance, the spread of the readings, and the standard deviation fit.</li>"
            "<li>It trains the corrector network, shows the error before and after, and saves "
            "the calibration file.</li></ol>"
            f"<p><b>How long</b>: about {total_min:.0f} minutes of scanning for {len(st)} stations, "
            "more with moving the plate (30–40 minutes for the paper's 30). With the virtual "
            f"calibration rig (no hardware needed; it simulates the {spec.model}) the wizard "
            "moves the plate itself and the whole run takes a few seconds.</p>"
            f"<p>{in_force}</p>"
        )
        text.setWordWrap(True)
        text.setTextFormat(Qt.TextFormat.RichText)
        layout = QVBoxLayout(self)
        layout.addWidget(text)
        layout.addStretch(1)
