"""The calibration wizard, driven against the virtual calibration rig.

The rig is the real in-process VirtualRobot of the calibration_rig world on a
worker thread, recording a real .irlog; the wizard's figures, training and
file are checked against independent references (the core's readers, the
recorded log, the paper's published network).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QWizard

from irmap_gui.core.calibration import (
    Calibration, CalibrationPlan, error_stats, fit_sigma, station_stats, stations_from_stream,
)
from irmap_gui.core.corrector import PAPER_CORRECTOR
from irmap_gui.core.scan import Pose, Scan
from irmap_gui.core.spec import PB9_01
from irmap_gui.device.simulator import VirtualRobot
from irmap_gui.store.irlog import read_log
from irmap_gui.ui.calibration_sources import CalibrationSource, LinkSource, VirtualRigSource
from irmap_gui.ui.calibration_wizard import CalibrationViewer, CalibrationWizard
from irmap_gui.ui.settings_store import SettingsStore

STATIONS = (20.0, 50.0, 80.0, 110.0, 140.0, 170.0, 200.0, 230.0, 260.0, 290.0)
WAIT_MS = 30000


# --------------------------------------------------------------------------
# helpers


@pytest.fixture
def settings(tmp_path):
    return SettingsStore(tmp_path / "settings.ini")


def make_wizard(qtbot, tmp_path, settings, **kw):
    kw.setdefault("plan", CalibrationPlan(stations_cm=STATIONS, scans_per_station=40))
    wiz = CalibrationWizard(settings=settings, calibrations_dir=tmp_path / "calibrations",
                            recordings_dir=tmp_path / "recordings", **kw)
    qtbot.addWidget(wiz)
    wiz.show()
    qtbot.waitExposed(wiz)
    return wiz


def rig_finished(wiz):
    for src in wiz.rig_sources:
        src.close()
        assert src.wait(10.0), "the rig thread did not end"


def go_to_collect(qtbot, wiz):
    assert wiz.currentPage() is wiz.intro_page
    wiz.next()
    assert wiz.currentPage() is wiz.link_page
    assert wiz.link_page.rig.isChecked()
    wiz.next()
    assert wiz.currentPage() is wiz.plan_page
    assert wiz.plan_page.isComplete()
    wiz.next()
    assert wiz.currentPage() is wiz.collect_page


def collect_all(qtbot, wiz):
    page = wiz.collect_page
    qtbot.waitUntil(lambda: page.state in ("done", "problem", "failed"), timeout=WAIT_MS)
    assert page.state == "done", page.problem.text() + page.source_error.text()


def recorded_items(path):
    """Events and scans of a log in order, read back with the store's reader."""
    from irmap_gui.device.protocol import FrameDecoder, ScanFrame

    contents = read_log(path)
    dec = FrameDecoder()
    items = []
    for rec in contents.records:
        if rec.kind == "EV":
            items.append(rec.data)
        elif rec.kind == "RX":
            for f in dec.feed(rec.data):
                if isinstance(f, ScanFrame):
                    items.append(Scan(f.seq, f.t_ms / 1000.0, f.ranges_cm()))
    return contents, items


class PlateMisplacedRobot(VirtualRobot):
    """A rig whose plate lands somewhere else for chosen stations (a user's slip)."""

    def __init__(self, *args, moves=None, **kw):
        super().__init__(*args, **kw)
        self.moves = dict(moves or {})

    def _command(self, cmd):
        super()._command(cmd)
        if cmd.name == "PLATE":
            cm = cmd.args[0] / 10.0
            if cm in self.moves:
                self.plate_cm = self.moves[cm]


def misplaced_rig(moves):
    def factory(path, seed):
        return VirtualRigSource(path, seed=seed, robot_factory=lambda world, s: PlateMisplacedRobot(
            world, seed=s, follow_path=False, moves=moves))
    return factory


# --------------------------------------------------------------------------
# the whole wizard


def test_whole_wizard_on_the_virtual_rig(qtbot, tmp_path, settings):
    applied = []
    wiz = make_wizard(qtbot, tmp_path, settings)
    wiz.calibration_applied.connect(applied.append)
    go_to_collect(qtbot, wiz)
    collect_all(qtbot, wiz)
    run = wiz.run
    assert sorted(run.accepted) == list(range(len(STATIONS)))
    assert all(r.size == 40 for r in run.accepted.values())

    wiz.next()
    assert wiz.currentPage() is wiz.results_page
    assert wiz.results_page.isComplete(), wiz.results_page.error.text()
    table = wiz.results_page.table
    np.testing.assert_array_equal(table.distances_cm, STATIONS)
    # Fig. 3(a) shows exactly the table's means, 3(c) the fit of eq. 1
    x, y = wiz.results_page.panel.fig3a.means.getData()
    np.testing.assert_allclose(x, STATIONS)
    np.testing.assert_allclose(y, table.means_cm)
    assert wiz.results_page.coeffs == pytest.approx(fit_sigma(table))
    # the simulated sensor reads long around 2 m, as the paper's does
    i200 = STATIONS.index(200.0)
    assert table.means_cm[i200] - 200.0 > 8.0
    # Fig. 3(b) starts at the paper's 200 cm station with the histogram of its readings
    panel = wiz.results_page.panel
    assert panel.station_box.currentData() == 200.0
    edges, counts = panel.fig3b.bars.getData()
    assert counts.sum() == 40
    coeff_rows = [panel.coeff_table.item(0, j).text() for j in range(3)]
    assert coeff_rows[2] == "0.0001"

    wiz.next()
    page = wiz.training_page
    assert wiz.currentPage() is page
    qtbot.waitUntil(lambda: not page.running, timeout=WAIT_MS)
    assert page.calibration is not None, page.result_box.text()
    assert page.isComplete()
    cal = page.calibration
    stats = error_stats(cal.corrector, cal.table)
    # claim 1 of the paper: the corrector greatly reduces the nonlinearity error
    assert stats["corrected_rms_cm"] < 0.25 * stats["raw_rms_cm"]
    # the error table shows the same numbers as the core computes
    err = page.correction.errors
    assert err.item(0, 1).text() == f"{stats['raw_rms_cm']:.2f} cm"
    assert err.item(1, 1).text() == f"{stats['corrected_rms_cm']:.2f} cm"
    _, cy = page.correction.fig6.corrected.getData()
    np.testing.assert_allclose(cy, cal.corrector.correct_cm(cal.table.means_cm))

    wiz.next()
    assert wiz.currentPage() is wiz.finish_page
    save_path = tmp_path / "calibrations" / "mine.json"
    wiz.finish_page.path.setText(str(save_path))
    finish = wiz.button(QWizard.WizardButton.FinishButton)
    assert finish.isVisible() and finish.isEnabled()
    with qtbot.waitSignal(wiz.calibration_saved, timeout=WAIT_MS):
        finish.click()
    assert wiz.result() == QWizard.DialogCode.Accepted
    rig_finished(wiz)

    # the saved file loads back, and the mapper runs with its corrector and sigma
    loaded = Calibration.load(save_path)
    assert loaded.corrector == cal.corrector
    assert applied and applied[0].corrector == loaded.corrector
    assert settings.calibration_path() == str(save_path)
    np.testing.assert_allclose(loaded.table.means_cm, table.means_cm)
    from irmap_gui.core.mapper import Mapper, MapperSettings

    spec = dataclasses.replace(PB9_01, sigma_coeffs=loaded.sigma_coeffs)
    mapper = Mapper(MapperSettings(), corrector=loaded.corrector, spec=spec)
    ranges = np.full(PB9_01.n_beams, np.nan)
    ranges[PB9_01.centre_beam] = float(table.means_cm[i200])
    mapper.step(Pose(330.0, -330.0, 0.0), ranges)
    assert mapper.corrector is loaded.corrector

    # the recording alone gives the same stations (a calibration can be redone offline)
    log = wiz.rig_sources[0].log_path
    contents, items = recorded_items(log)
    names = [r.data["event"] for r in contents.records if r.kind == "EV"]
    assert names[0] == "calibration_begin" and names[-1] == "calibration_end"
    assert names.count("station_begin") == len(STATIONS)
    run_from_log = stations_from_stream(items, source=log)
    np.testing.assert_allclose(run_from_log.table.means_cm, table.means_cm)
    np.testing.assert_array_equal(run_from_log.table.distances_cm, STATIONS)
    tx = [r.data for r in contents.records if r.kind == "TX"]
    assert b"$CMD,PLATE,2000" in b"".join(tx)


def test_cancel_keeps_the_previous_calibration(qtbot, tmp_path, settings):
    settings.set_calibration_path("/previous/calibration.json")
    applied = []
    wiz = make_wizard(qtbot, tmp_path, settings)
    wiz.calibration_applied.connect(applied.append)
    go_to_collect(qtbot, wiz)
    collect_all(qtbot, wiz)
    wiz.next()
    wiz.next()
    page = wiz.training_page
    qtbot.waitUntil(lambda: not page.running, timeout=WAIT_MS)
    wiz.reject()
    rig_finished(wiz)
    assert applied == []
    assert settings.calibration_path() == "/previous/calibration.json"
    assert not any((tmp_path / "calibrations").glob("*.json"))
    contents, _ = recorded_items(wiz.rig_sources[0].log_path)
    events = [r.data for r in contents.records if r.kind == "EV"]
    assert events[-1] == {"event": "calibration_end"}
    assert "cancelled" in events[-2]["text"]
