"""Export dialog: runs off the GUI thread, reports progress, shows failures, cancels."""

import threading
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from irmap_gui.store.session import load_session
from irmap_gui.ui.export_dialog import ExportDialog, TaskRunner

TIMEOUT_MS = 30000
FIXTURE = Path(__file__).resolve().parents[1] / "data" / "session_v1.irmap"


@pytest.fixture(scope="module")
def session():
    return load_session(FIXTURE)


def _dialog(qtbot, session, tmp_path, **kw):
    d = ExportDialog(session=session, base_path=tmp_path / "lab", **kw)
    qtbot.addWidget(d)
    d.show()
    return d


def test_defaults_follow_the_base_path(qtbot, session, tmp_path):
    d = _dialog(qtbot, session, tmp_path)
    assert d.rows["png"].check.isChecked()
    assert Path(d.rows["png"].edit.text()) == tmp_path / "lab.png"
    assert Path(d.rows["ros"].edit.text()) == tmp_path / "lab_ros"
    assert not d.rows["ros"].edit.isEnabled()  # unchecked rows are greyed out
    job = d.job()
    assert job.png == tmp_path / "lab.png" and job.ros is None and job.mcap is None
    assert job.crop_margin is None and job.png_scale == 1
    d.crop.setChecked(True)
    d.png_scale.setValue(4)
    assert d.job().crop_margin == 10 and d.job().png_scale == 4


def test_export_png_and_ros_in_the_background(qtbot, session, tmp_path):
    d = _dialog(qtbot, session, tmp_path)
    d.rows["png_gray"].check.setChecked(True)
    d.rows["ros"].check.setChecked(True)
    d.ros_scale.setChecked(True)
    d.rows["mcap"].check.setChecked(True)
    d.mcap_map_every.setValue(10)
    assert d.job().mcap_map_every == 10
    seen = []
    d.progress.valueChanged.connect(seen.append)
    with qtbot.waitSignal(d.export_finished, timeout=TIMEOUT_MS) as blocker:
        qtbot.mouseClick(d.export_button, qtbot_button())
        assert d.running and not d.export_button.isEnabled()
        assert d.close_button.text() == "Cancel"
    paths = [Path(p) for p in blocker.args[0]]
    assert paths == [tmp_path / "lab.png", tmp_path / "lab-gray.png",
                     tmp_path / "lab_ros" / "map.yaml", tmp_path / "lab_ros" / "map.png",
                     tmp_path / "lab.mcap"]
    with Image.open(tmp_path / "lab.png") as im:
        assert im.size == session.shape[::-1]
    assert yaml.safe_load((tmp_path / "lab_ros" / "map.yaml").read_text())["mode"] == "scale"
    qtbot.waitUntil(lambda: not d.running, timeout=TIMEOUT_MS)
    assert d.export_button.isEnabled() and d.close_button.text() == "Close"
    assert "Exported 5 files" in d.status.text()
    assert d.progress.value() == d.progress.maximum() and seen


def test_failure_is_shown_and_the_dialog_stays_usable(qtbot, session, tmp_path):
    blocker_file = tmp_path / "not_a_folder"
    blocker_file.write_text("x")
    d = _dialog(qtbot, session, tmp_path)
    d.rows["png"].check.setChecked(False)
    d.rows["csv"].check.setChecked(True)
    d.rows["csv"].edit.setText(str(blocker_file / "csv"))
    with qtbot.waitSignal(d.export_failed, timeout=TIMEOUT_MS) as blocker:
        assert d.start_export()
    msg = blocker.args[0]
    assert str(blocker_file) in msg
    qtbot.waitUntil(lambda: not d.running, timeout=TIMEOUT_MS)
    assert d.isVisible() and d.export_button.isEnabled()
    assert d.status.text().startswith("Export failed:") and str(blocker_file) in d.status.text()
    # fix the path and try again: it works
    d.rows["csv"].edit.setText(str(tmp_path / "csv"))
    with qtbot.waitSignal(d.export_finished, timeout=TIMEOUT_MS):
        assert d.start_export()
    assert (tmp_path / "csv" / "trajectory.csv").exists()


def test_bad_choices_are_refused_before_starting(qtbot, session, tmp_path):
    d = _dialog(qtbot, session, tmp_path)
    d.rows["png"].check.setChecked(False)
    assert not d.start_export() and "Nothing to export" in d.status.text()
    d.rows["png"].check.setChecked(True)
    d.rows["png"].edit.setText(str(tmp_path / "missing" / "m.png"))
    assert not d.start_export() and "does not exist" in d.status.text()
    d.rows["png"].edit.setText("")
    assert not d.start_export() and "choose where" in d.status.text()
    assert not d.running


def test_slow_session_does_not_block_the_window_and_cancel_works(qtbot, session, tmp_path):
    release = threading.Event()
    started = threading.Event()

    def slow_session():
        started.set()
        assert release.wait(20), "test did not release the worker"
        return session

    d = _dialog(qtbot, slow_session, tmp_path)
    with qtbot.waitSignal(d.export_cancelled, timeout=TIMEOUT_MS):
        assert d.start_export()
        assert started.wait(10)
        # the worker is blocked, the GUI thread is not: it still handles clicks
        qtbot.mouseClick(d.close_button, qtbot_button())
        assert d.status.text() == "Cancelling…" and d.isVisible()
        release.set()
    # Close while exporting meant "cancel, then close"
    qtbot.waitUntil(lambda: not d.isVisible(), timeout=TIMEOUT_MS)
    assert not (tmp_path / "lab.png").exists()


def test_task_runner_reports_result_and_errors(qtbot):
    ok = TaskRunner(lambda progress, cancel: (progress(1, 2, "half"), 42)[1])
    results, reports = [], []
    ok.succeeded.connect(results.append)
    ok.progressed.connect(lambda *a: reports.append(a))
    with qtbot.waitSignal(ok.stopped, timeout=TIMEOUT_MS):
        ok.start()
    assert results == [42] and reports == [(1, 2, "half")] and not ok.running
    bad = TaskRunner(lambda progress, cancel: open("/nonexistent/dir/file"))
    with qtbot.waitSignal(bad.failed, timeout=TIMEOUT_MS) as b2:
        bad.start()
    assert "/nonexistent/dir/file" in b2.args[0]
    qtbot.waitUntil(lambda: not bad.running, timeout=TIMEOUT_MS)


def test_screenshot_reads_clearly(qtbot, session, tmp_path):
    d = _dialog(qtbot, session, tmp_path)
    d.rows["ros"].check.setChecked(True)
    d.resize(d.sizeHint())
    img = d.grab()
    assert img.width() > 400 and img.height() > 250
    img.save(str(tmp_path / "export_dialog.png"))
    assert (tmp_path / "export_dialog.png").stat().st_size > 1000


def qtbot_button():
    from PySide6.QtCore import Qt

    return Qt.LeftButton


def _snapshot_of(session):
    from irmap_gui.core.snapshot import MapSnapshot

    return MapSnapshot(version=3, scan_index=session.scan_index, log_odds=session.log_odds,
                       counts=session.counts, cell_cm=session.cell_cm, x0_cm=session.x0_cm,
                       y0_cm=session.y0_cm)


def test_main_window_convention_snapshot_and_log(qtbot, session, tmp_path):
    """ExportDialog(parent, snapshot=..., log_path=..., settings=...) as File → Export… calls it."""
    import csv

    from irmap_gui.core.mapper import MapperSettings
    from irmap_gui.core.render import render_map_rgb

    log = tmp_path / "run-1.irlog"
    log.write_bytes(session.log_bytes)
    d = ExportDialog(None, snapshot=_snapshot_of(session), log_path=log,
                     settings=MapperSettings())
    qtbot.addWidget(d)
    assert Path(d.rows["png"].edit.text()) == tmp_path / "run-1.png"
    assert "run-1.irlog: 20 scans mapped, 351 × 351 cells of 5 cm" in d.findChild(
        type(d.status), "summary").text()
    d.rows["csv"].check.setChecked(True)
    with qtbot.waitSignal(d.export_finished, timeout=TIMEOUT_MS):
        assert d.start_export()
    with Image.open(tmp_path / "run-1.png") as im:
        assert (np.asarray(im) == render_map_rgb(session.probability(), session.counts)).all()
    with open(tmp_path / "run-1_csv" / "trajectory.csv", newline="") as f:
        rows = list(csv.reader(f))[1:]
    np.testing.assert_array_equal(np.array(rows, dtype=float), session.trajectory)


def test_without_a_log_mcap_and_csv_are_not_offered(qtbot, session):
    d = ExportDialog(None, _snapshot_of(session))
    qtbot.addWidget(d)
    assert not d.rows["mcap"].check.isEnabled() and not d.rows["csv"].check.isEnabled()
    assert d.rows["png"].check.isChecked()
