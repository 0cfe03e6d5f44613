"""The calibration wizard, driven against the virtual calibration rig.

The rig is the real in-process VirtualRobot of the calibration_rig world on a
worker thread, recording a real .irlog; the wizard's figures, training and
file are checked against independent references (the core's readers, the
recorded log, the paper's published network).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from PySide6.QtCore import SIGNAL, QObject, Qt, Signal
from PySide6.QtWidgets import QWizard

from irmap_gui.core.calibration import (
    Calibration, CalibrationPlan, error_stats, fit_sigma, station_stats, stations_from_stream,
)
from irmap_gui.core.corrector import PAPER_CORRECTOR
from irmap_gui.core.scan import Pose, Scan
from irmap_gui.core.spec import PB9_01
from irmap_gui.device.simulator import VirtualRobot
from irmap_gui.store.irlog import read_log
from irmap_gui.ui.calibration_sources import LinkSource, VirtualRigSource
from irmap_gui.ui.calibration_wizard import CalibrationViewer, CalibrationWizard
from irmap_gui.ui.settings_store import SettingsStore

STATIONS = (20.0, 50.0, 80.0, 110.0, 140.0, 170.0, 200.0, 230.0, 260.0, 290.0)
WAIT_MS = 30000


# --------------------------------------------------------------------------
# helpers


@pytest.fixture
def settings(tmp_path):
    return SettingsStore(tmp_path / "settings.ini")


_WINDOWS: list = []


@pytest.fixture(autouse=True)
def _delete_windows(qapp):
    """Delete this test's windows before the next test (not at interpreter exit).

    A deferred delete left for the end of the session runs while Python is
    tearing the pyqtgraph items down, and Qt's late virtual calls into them
    can crash the process.
    """
    from PySide6.QtCore import QCoreApplication, QEvent

    yield
    while _WINDOWS:
        w = _WINDOWS.pop()
        w.close()
        w.deleteLater()
    QCoreApplication.sendPostedEvents(None, QEvent.Type.DeferredDelete)
    qapp.processEvents()


def make_wizard(qtbot, tmp_path, settings, **kw):
    kw.setdefault("plan", CalibrationPlan(stations_cm=STATIONS, scans_per_station=40))
    wiz = CalibrationWizard(settings=settings, calibrations_dir=tmp_path / "calibrations",
                            recordings_dir=tmp_path / "recordings", **kw)
    _WINDOWS.append(wiz)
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


def collect_all(qtbot, wiz, timeout=WAIT_MS):
    page = wiz.collect_page
    qtbot.waitUntil(lambda: page.state in ("done", "problem", "failed"), timeout=timeout)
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
        return VirtualRigSource(path, spec=PB9_01, seed=seed, robot_factory=lambda world, s: PlateMisplacedRobot(
            world, seed=s, follow_path=False, moves=moves))
    return factory


# --------------------------------------------------------------------------
# the whole wizard


@pytest.mark.slow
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
    # ... and `irmap calibrate` on that log gives the very same calibration
    from irmap_gui.cli import main as irmap

    redone = tmp_path / "redone.json"
    assert irmap(["calibrate", log, "-o", str(redone), "--quiet"]) == 0
    again = Calibration.load(redone)
    np.testing.assert_array_equal(again.table.means_cm, loaded.table.means_cm)
    np.testing.assert_array_equal(again.sigma_coeffs, loaded.sigma_coeffs)
    assert again.corrector == loaded.corrector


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


# --------------------------------------------------------------------------
# the live link: the user places the plate and presses Collect (or Enter)


class FakeMappingWorker(QObject):
    """Stands in for the main window's worker: a scan signal and a recording."""

    scan_received = Signal(object)

    def __init__(self):
        super().__init__()
        self.events: list = []
        self.seq = 0

    def record_event(self, name, fields):
        self.events.append((name, dict(fields)))

    def emit_readings(self, readings_cm):
        for r in readings_cm:
            ranges = np.full(PB9_01.n_beams, np.nan)
            ranges[PB9_01.centre_beam] = r
            self.scan_received.emit(Scan(self.seq, self.seq * 0.16, ranges))
            self.seq += 1


def plate_readings(true_cm, n, seed):
    """Readings the paper's sensor would give: inverse of eq. 2, noise of eq. 1, whole mm."""
    rng = np.random.default_rng(seed)
    mean = PAPER_CORRECTOR.inverse_m(true_cm / 100.0) * 100.0
    return np.round(mean + rng.normal(0.0, float(PB9_01.sigma_cm(mean)), n), 1)


def test_live_link_station_with_too_few_valid_readings(qtbot, tmp_path, settings):
    worker = FakeMappingWorker()
    link = LinkSource(worker.scan_received, worker.record_event, port="/dev/ttyUSB0")
    stations = (30.0, 60.0, 90.0, 120.0, 150.0)
    wiz = make_wizard(qtbot, tmp_path, settings, link=link,
                      plan=CalibrationPlan(stations_cm=stations, scans_per_station=16))
    wiz.next()
    assert wiz.link_page.live.isChecked() and "/dev/ttyUSB0" in wiz.link_page.live.text()
    wiz.next()
    wiz.next()
    page = wiz.collect_page
    assert page.state == "ready"
    assert "place the plate at <b>30 cm</b>" in page.headline.text()
    assert not page.unattended.isVisible()  # only the virtual rig moves the plate itself

    # scans before Collect do not count (the user is still placing the plate)
    worker.emit_readings(plate_readings(50.0, 5, 0))
    assert page.flow.collector.progress()[0] == 0

    for i, d in enumerate(stations):
        qtbot.waitUntil(lambda: page.state == "ready", timeout=WAIT_MS)
        qtbot.keyClick(page.collect, Qt.Key.Key_Return)
        assert page.state == "collecting"
        if d == 60.0:
            # the plate wobbled out of the beam: 9 returns in 16 scans
            bad = plate_readings(d, 16, i)
            bad[9:] = np.nan
            worker.emit_readings(bad)
            assert page.state == "problem"
            text = page.problem.text()
            assert "Station 60 cm: too few valid readings (9, at least 10 needed)" in text
            assert "Retake station" in text and "Skip station" in text
            # not even "keep anyway" can save a station with too few readings
            assert not page.keep.isVisible() and "Keep it anyway" not in text
            page.keep_anyway()
            assert page.state == "problem"
            assert "cannot be kept" in page.problem.text()
            page.retake.click()
            assert page.state == "ready"
            assert not page.problem.isVisible()
            qtbot.keyClick(page.collect, Qt.Key.Key_Return)
        worker.emit_readings(plate_readings(d, 16, 100 + i))
    qtbot.waitUntil(lambda: page.state == "done", timeout=WAIT_MS)
    assert sorted(wiz.run.accepted) == [0, 1, 2, 3, 4]
    assert np.isfinite(wiz.run.accepted[1]).all()

    # the true distances went into the main recording, the retake marked as rejected
    names = [(n, f.get("index"), f.get("accepted")) for n, f in worker.events]
    assert names[0] == ("calibration_begin", None, None)
    assert worker.events[0][1]["plan"]["stations_cm"] == list(stations)
    assert names[3:6] == [("station_begin", 1, None), ("station_end", 1, False),
                          ("station_begin", 1, None)]
    assert ("station_begin", {"index": 3, "true_cm": 120.0}) in worker.events
    wiz.reject()
    assert worker.events[-1] == ("calibration_end", {})
    # the link is left connected to the main window, but no longer to the wizard
    assert worker.receivers(SIGNAL("scan_received(PyObject)")) == 0


# --------------------------------------------------------------------------
# bad input on the virtual rig: each gives its message and a way on


def test_no_plate_seen_is_caught_and_the_station_can_be_skipped(qtbot, tmp_path, settings):
    # the plate of the 80 cm station ends up out of the scanner's reach
    wiz = make_wizard(qtbot, tmp_path, settings, rig_factory=misplaced_rig({80.0: 450.0}))
    go_to_collect(qtbot, wiz)
    page = wiz.collect_page
    qtbot.waitUntil(lambda: page.state in ("problem", "done"), timeout=WAIT_MS)
    assert page.state == "problem"
    assert page.flow.current == STATIONS.index(80.0)
    text = page.problem.text()
    assert "Station 80 cm: no plate seen: 40 of 40 scans had no return" in text
    assert not page.unattended.isChecked()  # the unattended run stops for the user
    page.skip.click()
    assert page.stations.item(STATIONS.index(80.0), 1).text() == "skipped"
    page.unattended.setChecked(True)
    collect_all(qtbot, wiz)
    assert STATIONS.index(80.0) not in wiz.run.accepted
    assert len(wiz.run.accepted) == len(STATIONS) - 1
    wiz.next()
    assert wiz.results_page.isComplete()
    assert 80.0 not in wiz.results_page.table.distances_cm
    wiz.reject()
    rig_finished(wiz)
    # the recording says the station was not accepted, so an offline redo leaves it out too
    contents, items = recorded_items(wiz.rig_sources[0].log_path)
    ends = [r.data for r in contents.records if r.kind == "EV" and r.data["event"] == "station_end"]
    assert {"event": "station_end", "index": STATIONS.index(80.0), "accepted": False} in ends
    assert 80.0 not in stations_from_stream(items).table.distances_cm


def test_readings_not_monotonic_then_retaken(qtbot, tmp_path, settings):
    stations = tuple(float(d) for d in range(60, 160, 10))
    # the first time, the 120 cm plate stands at 104 cm: it passes the station
    # check (it reads within 20 % of 120 cm) but reads less than the 110 cm station
    class OnceMisplaced(PlateMisplacedRobot):
        def _command(self, cmd):
            super()._command(cmd)
            if cmd.name == "PLATE" and cmd.args[0] == 1200:
                self.moves.pop(120.0, None)

    def factory(path, seed):
        return VirtualRigSource(path, spec=PB9_01, seed=seed, robot_factory=lambda world, s: OnceMisplaced(
            world, seed=s, follow_path=False, moves={120.0: 104.0}))

    wiz = make_wizard(qtbot, tmp_path, settings, rig_factory=factory,
                      plan=CalibrationPlan(stations_cm=stations, scans_per_station=30))
    go_to_collect(qtbot, wiz)
    collect_all(qtbot, wiz)
    wiz.next()
    res = wiz.results_page
    assert not res.isComplete()
    text = res.error.text()
    assert "Readings are not monotonic in distance" in text
    assert "110 cm" in text and "120 cm" in text
    assert "Leave this station out of the fit" in text
    assert not wiz.button(QWizard.WizardButton.NextButton).isEnabled()

    # way on 1: leave the station out
    res.panel.choose_station(120.0)
    res.panel.leave_out.setChecked(True)
    assert res.isComplete(), res.error.text()
    assert 120.0 not in res.table.distances_cm
    res.panel.leave_out.setChecked(False)
    assert not res.isComplete()

    # way on 2: go back and collect it again (the plate now stands right)
    wiz.back()
    page = wiz.collect_page
    assert wiz.currentPage() is page and page.state == "done"
    page.stations.selectRow(stations.index(120.0))
    assert page.retake_selected.isEnabled()
    page.retake_selected.click()
    collect_all(qtbot, wiz)
    wiz.next()
    assert res.isComplete(), res.error.text()
    i = stations.index(120.0)
    assert res.table.means_cm[i] > res.table.means_cm[i - 1]
    wiz.reject()
    rig_finished(wiz)
    # the log holds both takes of station 120; the later, accepted one wins offline
    _, items = recorded_items(wiz.rig_sources[0].log_path)
    np.testing.assert_allclose(stations_from_stream(items).table.means_cm, res.table.means_cm)


def test_too_few_stations(qtbot, tmp_path, settings):
    wiz = make_wizard(qtbot, tmp_path, settings,
                      plan=CalibrationPlan(stations_cm=(50.0, 100.0, 150.0, 200.0, 250.0, 300.0),
                                           scans_per_station=20), unattended=False)
    wiz.next()
    wiz.next()
    plan = wiz.plan_page
    # a plan of 4 stations cannot be fitted: said on the page, Next is off
    plan.last.setValue(200.0)
    plan.first.setValue(50.0)
    plan.step.setValue(50.0)
    assert not plan.isComplete()
    assert "4 station(s) are too few" in plan.error.text()
    assert not wiz.button(QWizard.WizardButton.NextButton).isEnabled()
    plan.last.setValue(300.0)
    assert plan.isComplete() and not plan.error.isVisible()
    wiz.next()
    page = wiz.collect_page
    # collect two stations, skip the others but one: 3 accepted is too few
    for action in ("collect", "skip", "collect", "skip", "skip", "collect"):
        qtbot.waitUntil(lambda: page.state == "ready", timeout=WAIT_MS)
        if action == "skip":
            page.skip.click()
        else:
            page.collect.click()
            qtbot.waitUntil(lambda: page.state != "collecting", timeout=WAIT_MS)
    assert page.state == "done"
    assert "Too few stations for the fit" in page.instructions.text()
    wiz.next()
    res = wiz.results_page
    assert not res.isComplete()
    assert "too few stations for the fit: 3 accepted, at least 5 needed" in res.error.text().lower()
    assert "select skipped stations in the list and collect them" in res.error.text()
    wiz.back()
    for row in (1, 3):
        page.stations.selectRow(row)
        page.retake_selected.click()
        qtbot.waitUntil(lambda: page.state == "ready", timeout=WAIT_MS)
        page.collect.click()
        qtbot.waitUntil(lambda: page.state == "done", timeout=WAIT_MS)
    assert len(wiz.run.accepted) == 5
    wiz.next()
    assert res.isComplete(), res.error.text()
    wiz.reject()
    rig_finished(wiz)


def test_training_that_does_not_converge_and_a_cancelled_run(qtbot, tmp_path, settings, monkeypatch):
    wiz = make_wizard(qtbot, tmp_path, settings, train_max_iter=2, train_restarts=1)
    go_to_collect(qtbot, wiz)
    collect_all(qtbot, wiz)
    wiz.next()
    wiz.next()
    page = wiz.training_page
    qtbot.waitUntil(lambda: not page.running, timeout=WAIT_MS)
    assert page.result is not None and not page.result.converged
    text = page.result_box.text()
    assert "Training did not converge." in text
    assert "reached the goal MSE" in text
    assert "Train again" in text
    assert page.seed.value() == 1  # the next try starts from another seed
    assert not page.isComplete()
    assert page.use_anyway.isVisible()
    page.use_anyway.setChecked(True)
    assert page.isComplete()

    # a long run, stopped: nothing is produced, the way on is to train again.
    # The real training, held at each iteration until Stop is pressed, so it
    # cannot end on its own first, however fast or slow the machine
    import irmap_gui.core.calibration as calibration

    real_fit = calibration.fit_calibration

    def held_fit(*args, progress=None, cancel=None, **kw):
        def held_progress(iteration, mse):
            progress(iteration, mse)
            cancel.wait(WAIT_MS / 1000)

        return real_fit(*args, progress=held_progress, cancel=cancel, **kw)

    with monkeypatch.context() as m:
        m.setattr(calibration, "fit_calibration", held_fit)
        page.max_iter.setValue(5000)
        page.restarts.setValue(100)
        page.train.click()
        assert page.running and not page.isComplete()
        qtbot.waitUntil(lambda: len(page._points) > 0, timeout=WAIT_MS)
        page.stop.click()
        qtbot.waitUntil(lambda: not page.running, timeout=WAIT_MS)
    assert page.calibration is None
    assert "training cancelled; the previous corrector stays in force" in page.result_box.text().lower()
    assert not page.isComplete()

    page.restarts.setValue(4)
    page.max_iter.setValue(2000)
    page.train.click()
    qtbot.waitUntil(lambda: not page.running, timeout=WAIT_MS)
    assert page.result.converged, page.result_box.text()
    assert page.isComplete()
    wiz.reject()
    rig_finished(wiz)


def test_a_rig_that_fails_says_so(qtbot, tmp_path, settings):
    # a world without a calibration plate refuses PLATE
    def factory(path, seed):
        return VirtualRigSource(path, spec=PB9_01, seed=seed, robot_factory=lambda world, s: VirtualRobot(
            "lecture_room", seed=s, follow_path=False))

    wiz = make_wizard(qtbot, tmp_path, settings, rig_factory=factory)
    go_to_collect(qtbot, wiz)
    page = wiz.collect_page
    qtbot.waitUntil(lambda: page.state == "failed", timeout=WAIT_MS)
    text = page.source_error.text()
    assert "The virtual rig refused PLATE: world lecture_room has no calibration plate" in text
    assert "Back" in text and wiz.rig_sources[0].log_path in text
    assert not page.isComplete()
    wiz.reject()
    rig_finished(wiz)


def test_unwritable_save_location_keeps_the_wizard_open(qtbot, tmp_path, settings):
    wiz = make_wizard(qtbot, tmp_path, settings)
    go_to_collect(qtbot, wiz)
    collect_all(qtbot, wiz)
    wiz.next()
    wiz.next()
    qtbot.waitUntil(lambda: not wiz.training_page.running, timeout=WAIT_MS)
    wiz.next()
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    wiz.finish_page.path.setText(str(blocker / "cal.json"))
    saved = []
    wiz.calibration_saved.connect(saved.append)
    wiz.button(QWizard.WizardButton.FinishButton).click()
    qtbot.waitUntil(lambda: wiz.finish_page.error.isVisible(), timeout=WAIT_MS)
    assert wiz.isVisible() and wiz.currentPage() is wiz.finish_page
    assert f"Cannot save the calibration to {blocker / 'cal.json'}" in wiz.finish_page.error.text()
    assert saved == [] and settings.calibration_path() == ""
    # choosing another place works
    wiz.finish_page.path.setText(str(tmp_path / "ok"))
    with qtbot.waitSignal(wiz.calibration_saved, timeout=WAIT_MS) as sig:
        wiz.button(QWizard.WizardButton.FinishButton).click()
    assert sig.args == [str(tmp_path / "ok.json")]
    Calibration.load(tmp_path / "ok.json")
    rig_finished(wiz)


# --------------------------------------------------------------------------
# a saved calibration shows its figures again; start-up remembers it


def _synthetic_calibration(tmp_path):
    """A calibration fitted by the core alone from readings of the paper's sensor."""
    from irmap_gui.core.calibration import CalibrationTable, fit_calibration

    true = np.arange(10.0, 301.0, 10.0)
    readings = [plate_readings(d, 60, i) for i, d in enumerate(true)]
    table = CalibrationTable.from_readings(true, readings)
    cal, _ = fit_calibration(table, readings, restarts=2)
    path = cal.save(tmp_path / "cal.json")
    return cal, readings, path


def test_viewer_shows_a_saved_calibration_again(qtbot, tmp_path):
    cal, readings, path = _synthetic_calibration(tmp_path)
    viewer = CalibrationViewer.from_file(path)
    _WINDOWS.append(viewer)
    viewer.show()
    t = cal.table
    panel = viewer.characteristics
    x, y = panel.fig3a.means.getData()
    np.testing.assert_allclose(x, t.distances_cm)
    np.testing.assert_allclose(y, t.means_cm)
    # 3(b) at the paper's 200 cm, the histogram of that station's stored readings
    assert panel.station_box.currentData() == 200.0
    _, counts = panel.fig3b.bars.getData()
    assert counts.sum() == np.isfinite(readings[19]).sum() == 60
    gx, gy = panel.fig3b.gauss.getData()
    mean, std, n = station_stats(readings[19])
    assert gx[np.argmax(gy)] == pytest.approx(mean, abs=std / 10)
    # 3(c): the fitted polynomial, and the coefficients beside the paper's
    sx, sy = panel.fig3c.fit.getData()
    a, b, c = cal.sigma_coeffs
    np.testing.assert_allclose(sy, a * sx**2 + b * sx + c)
    assert panel.coeff_table.item(2, 2).text() == "0.7544"
    assert panel.coeff_table.item(1, 2).text() == "−0.0017"
    # Fig. 6 and its error table
    _, cy = viewer.correction.fig6.corrected.getData()
    np.testing.assert_allclose(cy, cal.corrector.correct_cm(t.means_cm))
    stats = error_stats(cal.corrector, t)
    assert viewer.correction.errors.item(1, 2).text() == f"{stats['corrected_max_cm']:.2f} cm"
    # the training's loss curve, from the file's training summary
    _, ly = viewer.loss.curve.getOriginalDataset()
    np.testing.assert_allclose(ly, cal.meta["training"]["history_mse_m2"])
    assert "cal.json" in viewer.windowTitle()
    assert "30 stations" in viewer.details.text()


def test_viewer_refuses_a_damaged_file_naming_it(qtbot, tmp_path):
    from irmap_gui.errors import FormatError

    _, _, path = _synthetic_calibration(tmp_path)
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(FormatError, match=str(path)):
        CalibrationViewer.from_file(path)


def test_remembered_calibration(tmp_path, settings):
    from irmap_gui.ui.calibration_wizard import remembered_calibration

    assert remembered_calibration(settings) == (None, None)
    cal, _, path = _synthetic_calibration(tmp_path)
    settings.set_calibration_path(str(path))
    loaded, problem = remembered_calibration(settings)
    assert problem is None and loaded.corrector == cal.corrector
    path.unlink()
    loaded, problem = remembered_calibration(settings)
    assert loaded is None and str(path) in problem and "gone" in problem
    path.write_text("{}")
    loaded, problem = remembered_calibration(settings)
    assert loaded is None and "format" in problem and str(path) in problem


@pytest.mark.slow
def test_the_paper_plan_in_full(qtbot, tmp_path, settings):
    """The default plan: 30 stations x 200 readings, unattended, trained, saved."""
    wiz = make_wizard(qtbot, tmp_path, settings, plan=CalibrationPlan())
    go_to_collect(qtbot, wiz)
    collect_all(qtbot, wiz, timeout=180000)  # 6000 scans; a loaded CI machine is slow
    assert len(wiz.run.accepted) == 30
    assert all(r.size == 200 for r in wiz.run.accepted.values())
    wiz.next()
    res = wiz.results_page
    assert res.isComplete()
    # with 200 readings per station the fit of eq. 1 is close to the paper's
    # (the virtual scanner's noise follows eq. 1)
    d = np.array([50.0, 150.0, 250.0])
    a, b, c = res.coeffs
    np.testing.assert_allclose(a * d**2 + b * d + c, PB9_01.sigma_cm(d), rtol=0.15)
    wiz.next()
    qtbot.waitUntil(lambda: not wiz.training_page.running, timeout=60000)
    assert wiz.training_page.result.converged
    wiz.next()
    with qtbot.waitSignal(wiz.calibration_saved, timeout=WAIT_MS):
        wiz.button(QWizard.WizardButton.FinishButton).click()
    rig_finished(wiz)


def test_a_plate_far_from_its_mark_can_be_kept_anyway(qtbot, tmp_path, settings):
    # the plate stands at 60 cm where the plan says 80: the readings are
    # plentiful but 20 cm off; the user may know better (e.g. a wrong mark)
    wiz = make_wizard(qtbot, tmp_path, settings, rig_factory=misplaced_rig({80.0: 60.0}))
    go_to_collect(qtbot, wiz)
    page = wiz.collect_page
    qtbot.waitUntil(lambda: page.state in ("problem", "done"), timeout=WAIT_MS)
    assert page.state == "problem"
    text = page.problem.text()
    assert "Station 80 cm: no plate seen: the mean reading" in text and "far from the plate" in text
    assert "Keep it anyway" in text and page.keep.isVisible()
    page.keep.click()
    i = STATIONS.index(80.0)
    assert i in wiz.run.accepted
    assert station_stats(wiz.run.accepted[i])[0] < 70.0
    wiz.reject()
    rig_finished(wiz)


@pytest.mark.slow
def test_check_on_stations_not_trained_on(qtbot, tmp_path, settings):
    # the paper's 30 stations (fewer readings): 20 train, 10 check
    wiz = make_wizard(qtbot, tmp_path, settings,
                      plan=CalibrationPlan(stations_cm=tuple(range(10, 301, 10)),
                                           scans_per_station=30), train_restarts=3)
    go_to_collect(qtbot, wiz)
    collect_all(qtbot, wiz)
    wiz.next()
    full = wiz.results_page.table
    wiz.next()
    page = wiz.training_page
    qtbot.waitUntil(lambda: not page.running, timeout=WAIT_MS)
    page.holdout.setChecked(True)  # trains again, holding every third station out
    assert page.running or page.calibration is not None
    qtbot.waitUntil(lambda: not page.running, timeout=WAIT_MS)
    cal = page.calibration
    assert cal is not None, page.result_box.text()
    held = np.array(cal.meta["check"]["table"]["distances_cm"])
    np.testing.assert_array_equal(held, np.arange(30.0, 300.0, 30.0))
    assert not set(held) & set(cal.table.distances_cm)
    assert len(cal.table) + len(held) == len(full)
    # Fig. 6 draws them apart, and the table rows hold their errors
    hx, hy = page.correction.fig6.held_out.getData()
    np.testing.assert_array_equal(hx, held)
    held_means = full.means_cm[np.isin(full.distances_cm, held)]
    np.testing.assert_allclose(hy, cal.corrector.correct_cm(held_means))
    after = cal.corrector.correct_cm(held_means) - held
    row = [page.correction.errors.item(3, j).text() for j in range(3)]
    assert row[0].startswith("not trained on, after")
    assert row[1] == f"{np.sqrt(np.mean(after ** 2)):.2f} cm"
    # claim 1, shown honestly: the correction holds between the training stations
    assert np.sqrt(np.mean(after ** 2)) < 0.35 * np.sqrt(np.mean((held_means - held) ** 2))
    wiz.next()
    assert "stations it was not trained on" in wiz.finish_page.summary.text()
    path = tmp_path / "held.json"
    wiz.finish_page.path.setText(str(path))
    with qtbot.waitSignal(wiz.calibration_saved, timeout=WAIT_MS):
        wiz.button(QWizard.WizardButton.FinishButton).click()
    rig_finished(wiz)
    loaded = Calibration.load(path)
    np.testing.assert_array_equal(loaded.holdout_table().distances_cm, held)
    viewer = CalibrationViewer.from_file(path)
    _WINDOWS.append(viewer)
    vx, _ = viewer.correction.fig6.held_out.getData()
    np.testing.assert_array_equal(vx, held)


def test_cancel_in_the_middle_of_a_station(qtbot, tmp_path, settings):
    # a paced rig (2x real time: 3 s a station), so the wizard is cancelled while collecting
    def factory(path, seed):
        return VirtualRigSource(path, spec=PB9_01, seed=seed, time_factor=2.0)

    wiz = make_wizard(qtbot, tmp_path, settings, rig_factory=factory)
    go_to_collect(qtbot, wiz)
    page = wiz.collect_page
    qtbot.waitUntil(lambda: page.state == "collecting" and page.flow.collector.progress()[0] >= 3,
                    timeout=WAIT_MS)
    source = wiz.rig_sources[0]
    wiz.reject()
    assert source.wait(10.0), "the rig thread did not stop"
    contents, _ = recorded_items(source.log_path)
    events = [r.data for r in contents.records if r.kind == "EV"]
    assert events[-3] == {"event": "station_end", "index": 0, "accepted": False}, events
    assert events[-2]["event"] == "note" and "cancelled" in events[-2]["text"]
    assert events[-1] == {"event": "calibration_end"}
    assert not contents.problems


def test_a_lost_link_stops_the_collection(qtbot, tmp_path, settings):
    worker = FakeMappingWorker()
    link = LinkSource(worker.scan_received, worker.record_event, port="/dev/ttyUSB0",
                      log_path=str(tmp_path / "main.irlog"))
    wiz = make_wizard(qtbot, tmp_path, settings, link=link)
    wiz.next()
    assert "main.irlog" in wiz.link_page.live_note.text()
    wiz.next()
    wiz.next()
    page = wiz.collect_page
    page.collect.click()
    worker.emit_readings(plate_readings(20.0, 5, 0))
    link.failed.emit("/dev/ttyUSB0: the device went away (cable pulled?)")
    assert page.state == "failed"
    text = page.source_error.text()
    assert "/dev/ttyUSB0: the device went away" in text and "Back" in text
    assert not page.collect.isEnabled() and not page.isComplete()
    # the way on: Back, then Next starts a new run on the (reconnected) link
    wiz.back()
    wiz.next()
    assert page.state == "ready" and not page.source_error.isVisible()
    begins = [n for n, _ in worker.events if n == "calibration_begin"]
    assert len(begins) == 2
    wiz.reject()


def test_changing_the_plan_starts_a_new_run(qtbot, tmp_path, settings):
    worker = FakeMappingWorker()
    link = LinkSource(worker.scan_received, worker.record_event, port="/dev/ttyUSB0")
    wiz = make_wizard(qtbot, tmp_path, settings, link=link,
                      plan=CalibrationPlan(stations_cm=STATIONS, scans_per_station=12))
    wiz.next()
    wiz.next()
    wiz.next()
    page = wiz.collect_page
    page.collect.click()
    worker.emit_readings(plate_readings(STATIONS[0], 12, 0))
    assert 0 in wiz.run.accepted
    # Back to the plan, and the same plan again: the run goes on where it was
    wiz.back()
    wiz.next()
    assert 0 in wiz.run.accepted and page.state == "ready" and page.flow.current == 1
    # another plan: a new run, recorded as such
    wiz.back()
    wiz.plan_page.scans.setValue(20)
    wiz.next()
    assert wiz.run.accepted == {} and wiz.run.plan.scans_per_station == 20
    assert page.flow.current == 0 and page.progress.maximum() == 20
    names = [n for n, _ in worker.events]
    assert names.count("calibration_begin") == 2
    i = names.index("calibration_end")
    assert worker.events[i - 1][0] == "note" and "plan" in worker.events[i - 1][1]["text"]
    assert worker.events[i + 1][1]["plan"]["scans_per_station"] == 20
    wiz.reject()


# --------------------------------------------------------------------------
# small helpers of the figures


def test_histogram_bins_are_whole_millimetres():
    from irmap_gui.ui.calibration_plots import histogram_edges

    rng = np.random.default_rng(3)
    for sigma in (0.7, 2.5, 9.0):
        r = np.round(rng.normal(150.0, sigma, 200), 1)  # the scanner's whole mm
        edges = histogram_edges(r)
        width_mm = np.diff(edges) * 10.0
        assert np.allclose(width_mm, np.round(width_mm[0])) and width_mm[0] >= 1
        assert len(edges) - 1 <= 25
        assert edges[0] < r.min() and edges[-1] > r.max()
        counts, _ = np.histogram(r, edges)
        assert counts.sum() == r.size
        # every bin holds the same number of distinct millimetre values
        mm = np.arange(round(r.min() * 10), round(r.max() * 10) + 1) / 10.0
        per_bin, _ = np.histogram(mm, edges)
        assert set(per_bin[:-1]) == {int(round(width_mm[0]))}


def test_coefficients_are_printed_like_the_paper():
    from irmap_gui.ui.calibration_plots import format_coefficient

    assert [format_coefficient(v) for v in (0.0001, -0.0017, 0.7544)] == \
        ["0.0001", "−0.0017", "0.7544"]
    assert format_coefficient(8.368e-05) == "0.000084"
    assert format_coefficient(0.0) == "0.0000"


def test_a_recorded_run_is_fitted_and_trained_again(qtbot, tmp_path, settings):
    # first a run on the rig, saved
    wiz = make_wizard(qtbot, tmp_path, settings)
    go_to_collect(qtbot, wiz)
    collect_all(qtbot, wiz)
    wiz.next()
    wiz.next()
    qtbot.waitUntil(lambda: not wiz.training_page.running, timeout=WAIT_MS)
    first = wiz.training_page.calibration
    wiz.reject()
    rig_finished(wiz)
    log = wiz.rig_sources[0].log_path

    # then its recording, in a new wizard: straight from the scanner page to the results
    again = make_wizard(qtbot, tmp_path, settings)
    again.next()
    page = again.link_page
    page.recorded.setChecked(True)
    garbage = tmp_path / "garbage.irlog"
    garbage.write_bytes(b"\x00\x01 not a log\n")
    page.log_path.setText(str(garbage))
    again.next()
    qtbot.waitUntil(lambda: page.error.isVisible(), timeout=WAIT_MS)
    assert str(garbage) in page.error.text() and "Choose another recording" in page.error.text()
    assert again.currentPage() is page
    page.log_path.setText(log)
    again.next()
    qtbot.waitUntil(lambda: again.currentPage() is again.results_page, timeout=WAIT_MS)
    res = again.results_page
    assert res.isComplete(), res.error.text()
    assert log in res.note.text()
    np.testing.assert_array_equal(res.table.means_cm, first.table.means_cm)
    again.next()
    qtbot.waitUntil(lambda: not again.training_page.running, timeout=WAIT_MS)
    # same stations, same seed: the very same corrector
    assert again.training_page.calibration.corrector == first.corrector
    assert again.training_page.calibration.meta["source_log"] == log
    again.next()
    with qtbot.waitSignal(again.calibration_saved, timeout=WAIT_MS):
        again.button(QWizard.WizardButton.FinishButton).click()
    # the recording was only read
    assert read_log(log).records[-1].data == {"event": "calibration_end"}


def test_scans_with_too_few_beams_for_the_plan(qtbot, tmp_path, settings):
    worker = FakeMappingWorker()
    link = LinkSource(worker.scan_received, worker.record_event, port="/dev/ttyUSB0")
    wiz = make_wizard(qtbot, tmp_path, settings, link=link)
    wiz.next()
    wiz.next()
    wiz.plan_page.central.setChecked(True)  # beams 43..47
    wiz.next()
    page = wiz.collect_page
    page.collect.click()
    worker.scan_received.emit(Scan(0, 0.0, np.full(31, 50.0)))  # a 31-beam scanner
    assert page.state == "failed"
    assert "Scan has 31 beams; the plan averages beam 47" in page.source_error.text()
    assert worker.events[-1] == ("station_end", {"index": 0, "accepted": False})
    wiz.reject()


def test_enter_collects_and_goes_on(qtbot, tmp_path, settings):
    worker = FakeMappingWorker()
    link = LinkSource(worker.scan_received, worker.record_event, port="/dev/ttyUSB0")
    stations = (20.0, 40.0, 60.0, 80.0, 100.0)
    wiz = make_wizard(qtbot, tmp_path, settings, link=link,
                      plan=CalibrationPlan(stations_cm=stations, scans_per_station=10))
    wiz.next()
    wiz.next()
    wiz.next()
    page = wiz.collect_page
    wiz.activateWindow()
    qtbot.waitActive(wiz)
    # Enter anywhere on the page, not only on the Collect button
    for i, d in enumerate(stations):
        assert page.state == "ready"
        page.histogram.setFocus()
        qtbot.keyClick(page.histogram, Qt.Key.Key_Return)
        assert page.state == "collecting"
        worker.emit_readings(plate_readings(d, 10, i))
    assert page.state == "done"
    # all stations done: Enter means Next
    page.histogram.setFocus()
    qtbot.keyClick(page.histogram, Qt.Key.Key_Return)
    assert wiz.currentPage() is wiz.results_page
    wiz.reject()


def _histogram_total(plot) -> int:
    _, counts = plot.bars.getData()
    return 0 if counts is None else int(round(float(np.sum(counts))))


def test_the_bar_the_text_and_the_histogram_count_the_same_readings(qtbot, tmp_path, settings):
    # a paced rig (2x real time), so the page is looked at many times while collecting
    def factory(path, seed):
        return VirtualRigSource(path, spec=PB9_01, seed=seed, time_factor=2.0)

    wiz = make_wizard(qtbot, tmp_path, settings, rig_factory=factory)
    go_to_collect(qtbot, wiz)
    page = wiz.collect_page
    seen = set()

    def agree():
        shown = page.shown
        if page.state != "collecting" or shown is None or shown.taken == 0:
            return False
        assert page.progress.value() == shown.taken
        assert page.progress.maximum() == shown.wanted == 40
        assert f"{shown.valid} of {shown.taken} readings valid" in page.stats.text()
        assert _histogram_total(page.histogram) == shown.valid
        seen.add(shown.taken)
        return len(seen) >= 4

    qtbot.waitUntil(agree, timeout=WAIT_MS)
    wiz.reject()
    rig_finished(wiz)


def test_the_histograms_legend_leaves_its_bars_uncovered(qtbot):
    from PySide6.QtCore import QPointF, QRectF
    from PySide6.QtWidgets import QApplication

    from irmap_gui.ui.calibration_plots import DistributionPlot

    plot = DistributionPlot(title="Readings at 150 cm")
    qtbot.addWidget(plot)
    plot.resize(420, 300)
    plot.show()
    qtbot.waitExposed(plot)
    # flat: every bar as tall as the tallest, the legend's corner included
    readings = np.round(np.linspace(140.0, 160.0, 200), 1)
    plot.set_readings(readings, true_cm=150.0)
    vb = plot.getPlotItem().getViewBox()
    item = plot.getPlotItem().legend
    qtbot.waitUntil(lambda: vb.height() > 100 and item.boundingRect().height() > 20, timeout=WAIT_MS)
    QApplication.processEvents()  # the layout requests posted by the new legend text
    legend = item.sceneBoundingRect()
    edges, counts = plot.bars.getData()
    assert len(counts) > 3
    for left, right, n in zip(edges[:-1], edges[1:], counts):
        top_left = vb.mapViewToScene(QPointF(float(left), float(n)))
        bottom_right = vb.mapViewToScene(QPointF(float(right), 0.0))
        bar = QRectF(top_left, bottom_right).normalized()
        assert not legend.intersects(bar), (left, n, legend, bar)
    assert vb.sceneBoundingRect().contains(vb.mapViewToScene(QPointF(150.0, float(max(counts)))))


# --------------------------------------------------------------------------
# another scanner's profile: the plan, the centre beam and the texts follow it


def _urg():
    from irmap_gui.core.sensors import load_sensor

    return load_sensor("urg-04lx")


def test_the_plan_and_texts_follow_a_urg_04lx_profile(qtbot, tmp_path, settings):
    urg = _urg()
    wiz = make_wizard(qtbot, tmp_path, settings, spec=urg, plan=None)
    assert "URG-04LX" in wiz.intro_page.title()
    wiz.next()
    # the virtual rig simulates the profile's own scanner: offered, and chosen without a robot
    assert wiz.link_page.rig.isEnabled() and wiz.link_page.rig.isChecked()
    note = wiz.link_page.findChild(QObject, "rig_note").text()
    assert "simulated Hokuyo URG-04LX" in note and "range error of its own" in note
    page = wiz.plan_page
    assert (page.first.value(), page.last.value(), page.step.value()) == (20.0, 560.0, 20.0)
    assert "beam 340" in page.centre.text() and "URG-04LX" in page.subTitle()
    plan = page.plan()
    assert plan.stations_cm[0] == 20.0 and plan.stations_cm[-1] == 560.0
    assert plan.centre_beam == 340 and plan.beams == "centre"


def test_a_urg_04lx_is_calibrated_on_its_centre_beam_over_a_live_link(qtbot, tmp_path, settings):
    urg = _urg()
    worker = FakeMappingWorker()
    link = LinkSource(worker.scan_received, worker.record_event, port="/dev/ttyACM0")
    stations = (100.0, 200.0, 300.0, 400.0, 500.0)
    wiz = make_wizard(qtbot, tmp_path, settings, link=link, spec=urg,
                      plan=CalibrationPlan(stations_cm=stations, scans_per_station=12, centre_beam=340))
    wiz.next()
    wiz.next()
    wiz.next()
    page = wiz.collect_page
    rng = np.random.default_rng(0)
    for d in stations:
        qtbot.waitUntil(lambda: page.state == "ready", timeout=WAIT_MS)
        page.collect.click()
        for _ in range(12):
            ranges = np.full(urg.n_beams, 999.0)  # the middle beam (341) sees something else
            ranges[urg.centre_beam] = round(d + rng.normal(0.0, 1.0), 1)
            worker.scan_received.emit(Scan(worker.seq, worker.seq * 0.1, ranges))
            worker.seq += 1
    qtbot.waitUntil(lambda: page.state in ("done", "problem"), timeout=WAIT_MS)
    assert page.state == "done", page.problem.text()
    means = [float(np.mean(wiz.run.accepted[i])) for i in range(len(stations))]
    np.testing.assert_allclose(means, stations, atol=1.5)
    begin = [f for n, f in worker.events if n == "calibration_begin"][0]
    assert begin["plan"]["centre_beam"] == 340


def test_the_virtual_rig_collects_a_urg_04lx_run_on_its_centre_beam(qtbot, tmp_path, settings):
    from irmap_gui.device.range_error import URG_04LX_ERROR
    from irmap_gui.store.calibration_log import read_calibration_run

    urg = _urg()
    stations = (40.0, 170.0, 300.0, 430.0, 560.0)  # evenly spaced: the plan page keeps them
    wiz = make_wizard(qtbot, tmp_path, settings, spec=urg,
                      plan=CalibrationPlan(stations_cm=stations, scans_per_station=20, centre_beam=340))
    go_to_collect(qtbot, wiz)
    collect_all(qtbot, wiz, timeout=60_000)
    assert wiz.run.plan.stations_cm == stations
    rig_finished(wiz)
    # the rig's readings: the URG's own range error at each plate, its profile's noise around it
    means = np.array([np.nanmean(wiz.run.accepted[i]) for i in range(len(stations))])
    err = means - np.array(stations)
    np.testing.assert_allclose(err, URG_04LX_ERROR.error_cm(np.array(stations)),
                               atol=3.0 * float(urg.sigma_cm(560.0)) / np.sqrt(20))
    assert np.all(np.abs(err) < 0.01 * np.array(stations) + 1.0)
    # the recording names its scanner: read back, it gives the same stations on beam 340
    path = wiz.rig_sources[0].log_path
    run = read_calibration_run(path)
    assert run.plan.centre_beam == 340
    np.testing.assert_allclose(run.table.means_cm, means, atol=1e-9)
