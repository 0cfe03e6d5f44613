"""The settings dock follows Open Log: a log that names its scanner maps with
that scanner's R_max, and the dock shows (and applies) that value."""

from __future__ import annotations

import os
import sys

from conftest import SAMPLE_LOG, TIMEOUT_MS

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "store"))
import readers_data as rd  # noqa: E402


def _opened(qtbot, win, path):
    win.open_log(path)
    qtbot.waitUntil(lambda: win.replay_controls.n_scans > 0 and win._log_path == str(path),
                    timeout=TIMEOUT_MS)


def test_the_dock_shows_the_r_max_of_a_log_that_names_its_scanner(qtbot, make_window, tmp_path):
    log = rd.write_carmen(tmp_path / "run.clf", rd.simulated_run(n=12))
    win = make_window()
    dock = win.settings_panel
    assert dock.r_max.value() == 300.0  # the PB9-01's
    _opened(qtbot, win, log)
    assert dock.r_max.value() == rd.MAX_M * 100.0
    assert "from the log" in dock.sensor_label.text()
    # applying the dock keeps the log's R_max instead of putting the old one back
    dock.apply_now()
    qtbot.waitUntil(lambda: win.worker.settings.r_max_cm == rd.MAX_M * 100.0, timeout=TIMEOUT_MS)
    assert dock.settings().r_max_cm == rd.MAX_M * 100.0

    # a log that names no scanner maps to the app's R_max again, and the dock says so
    _opened(qtbot, win, SAMPLE_LOG)
    qtbot.waitUntil(lambda: dock.r_max.value() == 300.0, timeout=TIMEOUT_MS)
    assert "from the log" not in dock.sensor_label.text()
    assert win.worker.settings.r_max_cm == 300.0


def test_the_calibration_wizard_takes_the_scanner_of_the_open_log(qtbot, make_window, tmp_path):
    log = rd.write_carmen(tmp_path / "run.clf", rd.simulated_run(n=12))
    win = make_window()
    _opened(qtbot, win, log)
    win.open_calibration_wizard()
    wiz = win.calibration_window
    qtbot.waitUntil(lambda: wiz.isVisible(), timeout=TIMEOUT_MS)
    try:
        assert wiz.spec.n_beams == rd.N_BEAMS and wiz.spec.name != "pb9-01"
        assert wiz.initial_plan.stations_cm[-1] <= rd.MAX_M * 100.0
        assert wiz.rig_available  # the rig simulates any profile's scanner
    finally:
        wiz.reject()
