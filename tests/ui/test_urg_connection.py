"""A URG connection in the app: recorded like the robot's, its baud, and the mount of what is mapped.

The scanner is the virtual URG-04LX on a pseudo-terminal (and, in one case,
the robot's odometry on a second one), opened as a typed serial port with
*Scanner* set to the URG: the path a real scanner takes.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest
from conftest import REPO, TIMEOUT_MS, wait_scans
from irmap_gui.device.virtual_urg import start_pty
from irmap_gui.store.irlog import read_log
from irmap_gui.store.readers import open_log_file


def _connect_urg(qtbot, win, runner, odometry: bool, baud: int | None = None) -> None:
    panel = win.connection_panel
    panel.select_port(f"serial:{runner.path}")
    panel.scanner_combo.setCurrentIndex(panel.scanner_combo.findData("urg"))
    if odometry:
        panel.odom_port_edit.setText(str(runner.odom_path))
    if baud is not None:
        panel.scanner_baud_combo.setCurrentText(str(baud))
    panel.connect_button.click()
    qtbot.waitUntil(lambda: win._link_state == "connected", timeout=TIMEOUT_MS)


def _record_a_urg(qtbot, make_window, recordings_dir, odometry: bool):
    """Connect, map some scans, disconnect: the log, the scans the app mapped, the window."""
    runner = start_pty("lecture_room", seed=0, odometry=odometry)
    try:
        win = make_window()
        _connect_urg(qtbot, win, runner, odometry)
        # recording starts with the connection, as for the robot: REC and the file's name
        qtbot.waitUntil(lambda: win.recording, timeout=TIMEOUT_MS)
        path = win.recording_path
        assert path.startswith(str(recordings_dir)) and path.endswith(".irlog")
        assert "REC" in win.rec_label.text() and os.path.basename(path) in win.rec_label.text()
        assert os.path.exists(path + ".recording")   # open: recoverable after a crash
        wait_scans(qtbot, win, 12)
        # the settings dock shows what the link maps with: the URG's profile and settings
        dock = win.settings_panel
        assert "urg-04lx" in dock.sensor_label.text() and "from the link" in dock.sensor_label.text()
        assert dock.r_max.value() == 560.0 and dock.correction.currentData() == "raw"
        # the Device line says what the scanner told (VV, PP), like a robot's $ID
        qtbot.waitUntil(lambda: "URG-04LX" in win.connection_panel.identity_label.text(),
                        timeout=TIMEOUT_MS)
        assert "SCIP 2.0" in win.connection_panel.identity_label.text()
        assert "682 beams" in win.connection_panel.identity_label.text()
        win.toggle_connection()
        qtbot.waitUntil(lambda: not win.recording and win._link_state == "disconnected",
                        timeout=TIMEOUT_MS)
    finally:
        runner.stop()
    assert "REC" not in win.rec_label.text() and not os.path.exists(path + ".recording")
    assert ("info", f"recording saved: {path}") in win.message_log.messages()
    mapped = win.replay_controls.n_scans   # the live session, browsable once it ended
    assert mapped >= 12
    log = read_log(path)
    assert log.meta["protocol"] == "scip2" and ("odom_port" in log.meta) == odometry
    assert not log.problems
    return path, mapped, win


@pytest.mark.slow  # irmap replay in a process of its own: about 4 s of start-up
def test_a_urg_with_its_odometry_port_is_recorded_and_replays_headless(qtbot, make_window,
                                                                       recordings_dir):
    path, mapped, win = _record_a_urg(qtbot, make_window, recordings_dir, odometry=True)
    out = subprocess.run([sys.executable, "-m", "irmap_gui.cli", "replay", path, "--json",
                          "--quiet"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["format"] == "scip2" and summary["sensor"]["name"] == "urg-04lx"
    # the same scans as the app mapped (the combiner may hold the last one back: ±1 at the end)
    assert abs(summary["scans"] - mapped) <= 1, (summary["scans"], mapped)
    assert summary["mapped_scans"] == summary["scans"] and summary["scans_without_pose"] <= 2
    assert summary["pose"] == "odometry"
    # the robot after it maps with the app's own scanner and settings again, and the dock says so
    win.connect_demo("lecture_room")
    qtbot.waitUntil(lambda: win._link_state == "connected", timeout=TIMEOUT_MS)
    dock = win.settings_panel
    qtbot.waitUntil(lambda: "pb9-01" in dock.sensor_label.text(), timeout=TIMEOUT_MS)
    assert dock.r_max.value() == 300.0 and dock.correction.currentData() == "nn"
    assert win.worker.pipeline.spec.name == "pb9-01"


def test_a_urg_alone_is_recorded_and_reopens_with_file_open_log(qtbot, make_window, recordings_dir):
    path, mapped, win = _record_a_urg(qtbot, make_window, recordings_dir, odometry=False)
    replay = open_log_file(path, None)
    assert replay.format == "scip2" and replay.spec.name == "urg-04lx"
    assert abs(len(replay) - mapped) <= 1, (len(replay), mapped)
    assert all(s.pose is None for s in replay.scans)   # no odometry: placed by scan matching
    # File → Open Log takes it like any log, with the scanner it names
    win.open_log(path)
    qtbot.waitUntil(lambda: "from the log" in win.settings_panel.sensor_label.text()
                    and win.replay_controls.n_scans == len(replay), timeout=TIMEOUT_MS)
    assert "urg-04lx" in win.settings_panel.sensor_label.text()
    win.commands.seek.emit(len(replay))
    qtbot.waitUntil(lambda: win.snapshot is not None and win.snapshot.scan_index == len(replay),
                    timeout=TIMEOUT_MS)
    assert win.snapshot.counts.sum() > 1000


def test_the_scanner_baud_is_the_rate_its_port_is_opened_at(qtbot, make_window):
    panel_spec = {}
    runner = start_pty("lecture_room", seed=0, odometry=False)
    try:
        win = make_window()
        panel = win.connection_panel
        panel.connect_requested.connect(panel_spec.update)
        _connect_urg(qtbot, win, runner, odometry=False, baud=19200)
        assert panel_spec["scanner_baud"] == 19200
        link = win.worker.pipeline._link
        assert link.baud == 19200 and link._ser.baudrate == 19200
        wait_scans(qtbot, win, 3)             # a pty does not care: the scanner answers
        qtbot.waitUntil(lambda: win.recording, timeout=TIMEOUT_MS)
        path = win.recording_path
        win.toggle_connection()
        qtbot.waitUntil(lambda: not win.recording, timeout=TIMEOUT_MS)
    finally:
        runner.stop()
    # the recording's header says the rate, as irmap record --scip --baud writes it
    assert read_log(path).meta["baud"] == 19200


def test_the_mount_fields_show_and_apply_the_mount_of_the_log_being_mapped(qtbot, make_window,
                                                                          tmp_path):
    """A log whose scanner has a mount of its own: the dock shows that mount, not its profile's."""
    from conftest import SAMPLE_LOG
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "store"))
    import readers_data as rd

    run = rd.simulated_run(n=12)
    log = rd.write_carmen(tmp_path / "run.clf", run)
    win = make_window()
    dock = win.settings_panel
    assert dock.mount_x.value() == 12.0                     # the PB9-01's mount
    win.open_log(log)
    qtbot.waitUntil(lambda: "from the log" in dock.sensor_label.text(), timeout=TIMEOUT_MS)
    log_mount = win.worker.pipeline.spec.mount
    assert (log_mount.x_cm, log_mount.y_cm) != (12.0, 0.0)  # a scanner of the log's own
    assert dock.mount_x.value() == log_mount.x_cm and dock.mount_y.value() == log_mount.y_cm
    def mapped_at(mount) -> bool:
        got = win.worker.pipeline._cm.mapper.mount
        return all(math.isclose(a, b, abs_tol=1e-9)
                   for a, b in zip((got.x_cm, got.y_cm, got.theta_rad), mount))

    # applying the dock unchanged keeps the log's mount...
    dock.apply_now()
    qtbot.waitUntil(lambda: win.worker.settings is not None, timeout=TIMEOUT_MS)
    assert dock.settings().mount is None
    assert mapped_at((log_mount.x_cm, log_mount.y_cm, log_mount.theta_rad))
    # ...and a moved field reaches the mapper of this log
    dock.mount_x.setValue(log_mount.x_cm + 7.0)
    dock.apply_now()
    want = (log_mount.x_cm + 7.0, log_mount.y_cm, log_mount.theta_rad)

    qtbot.waitUntil(lambda: mapped_at(want), timeout=TIMEOUT_MS)
    assert dock.spec().mount == dock.sensor.mount           # the dock's own profile keeps its mount
    # back to the log's own mount, then a log of the dock's own scanner: its mount again
    dock.mount_x.setValue(log_mount.x_cm)
    dock.apply_now()
    qtbot.waitUntil(lambda: win.worker.settings.mount is None, timeout=TIMEOUT_MS)
    win.open_log(SAMPLE_LOG)
    qtbot.waitUntil(lambda: "from the log" not in dock.sensor_label.text(), timeout=TIMEOUT_MS)
    assert dock.mount_x.value() == 12.0 and "from the log" not in dock.sensor_label.text()
    assert math.isclose(dock.spec().mount.x_cm, 12.0)


def test_the_panel_shows_the_rows_of_what_is_selected(qtbot):
    from irmap_gui.pipeline.sources import VIRTUAL_URGS
    from irmap_gui.ui.connection_panel import ConnectionPanel

    panel = ConnectionPanel()
    qtbot.addWidget(panel)
    panel.show()
    form = panel._form
    shown = lambda w: form.isRowVisible(w)  # noqa: E731
    panel.select_port("serial:/dev/ttyACM0")
    assert panel.port_combo.currentIndex() == -1     # a typed path, not the entry listed first
    assert not shown(panel.scanner_baud_combo) and not shown(panel.odom_port_edit)
    assert not shown(panel._odom_error_row) and panel.baud_label.text() == "Baud"
    panel.scanner_combo.setCurrentIndex(panel.scanner_combo.findData("urg"))
    assert shown(panel.scanner_baud_combo) and shown(panel.odom_port_edit)
    assert panel.port_spec()["scanner_baud"] == 115200          # Hokuyo's library's default
    # the Baud row is the odometry port's, greyed until there is one
    assert panel.baud_label.text() == "Odometry baud" and not panel.baud_combo.isEnabled()
    panel.odom_port_edit.setText("/dev/ttyUSB0")
    assert panel.baud_combo.isEnabled() and panel.framing_combo.isEnabled()
    panel.scanner_baud_combo.setCurrentText("19200")
    spec = panel.port_spec()
    assert (spec["scanner_baud"], spec["baud"], spec["odom_port"]) == (19200, 115200, "/dev/ttyUSB0")
    # a virtual robot shows its scanner and its odometry error; a serial port gets the choice back
    panel.select_port("virtual:lecture_room")
    assert panel.scanner_combo.currentData() == "irmap" and not panel.scanner_combo.isEnabled()
    assert shown(panel._odom_error_row) and not shown(panel.odom_port_edit)
    panel.select_port(f"virtual_urg:{next(iter(VIRTUAL_URGS))}")
    assert panel.scanner_combo.currentData() == "urg" and not shown(panel._odom_error_row)
    assert not shown(panel.scanner_baud_combo)      # its ptys are opened at no rate of the user's
    panel.select_port("serial:/dev/ttyACM0")
    assert panel.scanner_combo.currentData() == "urg" and panel.scanner_combo.isEnabled()
    assert panel.port_spec()["scanner_baud"] == 19200


def test_typing_over_a_listed_entry_leaves_it(qtbot):
    from irmap_gui.ui.connection_panel import ConnectionPanel

    panel = ConnectionPanel()
    qtbot.addWidget(panel)
    panel.select_port("virtual:lecture_room")
    assert panel.current_port_key() == "virtual:lecture_room"
    panel.port_combo.lineEdit().selectAll()
    qtbot.keyClicks(panel.port_combo.lineEdit(), "/dev/ttyACM0")
    assert panel.port_combo.currentIndex() == -1 and panel.current_port_key() == "serial:/dev/ttyACM0"
    assert panel.port_combo.lineEdit().cursorPosition() == len("/dev/ttyACM0")


def test_the_device_line_keeps_all_its_lines_in_a_narrow_dock(qtbot):
    """A wrapped label's own size hint counts fewer lines than it has at the dock's width."""
    from irmap_gui.ui.connection_panel import ConnectionPanel

    panel = ConnectionPanel(virtual_robots={})
    qtbot.addWidget(panel)
    panel.resize(285, 300)
    panel.show()
    qtbot.waitExposed(panel)
    label = panel.identity_label
    panel.set_identity({"model": "URG-04LX", "firmware": "3.4.03(17/Dec./2012)", "n_beams": 682,
                        "scan_period_ms": 100, "protocol": "SCIP 2.0"})
    need = label.heightForWidth(label.width())
    assert need > 2 * label.fontMetrics().height()           # it wraps to 3 lines or more...
    assert label.minimumHeight() == need                      # ...and asks for all of them
    panel.set_identity(None)                                  # "—" again: one line's height
    assert label.minimumHeight() == label.heightForWidth(label.width()) < need


def test_a_urg_connection_is_remembered_for_the_next_start(qtbot, make_window, tmp_path):
    from irmap_gui.ui.connection_panel import ConnectionPanel
    from irmap_gui.ui.settings_store import SettingsStore

    panel = ConnectionPanel(virtual_robots={})
    qtbot.addWidget(panel)
    panel.select_port("serial:/dev/ttyACM0")
    panel.scanner_combo.setCurrentIndex(panel.scanner_combo.findData("urg"))
    panel.scanner_baud_combo.setCurrentText("19200")
    panel.odom_port_edit.setText("/dev/ttyUSB0")
    store = SettingsStore(tmp_path / "remember.ini")
    store.set_connection(**panel.remembered(panel.port_spec()))
    win = make_window(settings_store=SettingsStore(tmp_path / "remember.ini"))
    again = win.connection_panel
    assert again.current_port_key() == "serial:/dev/ttyACM0"
    assert again.scanner_combo.currentData() == "urg"
    spec = again.port_spec()
    assert (spec["kind"], spec["scanner_baud"], spec["odom_port"]) == ("urg", 19200, "/dev/ttyUSB0")
