"""Connection, driving and recording against the virtual robot on real pseudo-terminals."""

from __future__ import annotations

import math
from pathlib import Path

from conftest import TIMEOUT_MS, wait_scans
from irmap_gui.device.virtual_port import start_pty
from irmap_gui.store.irlog import read_log
from irmap_gui.store.replay import Replay


def _connected(qtbot, win):
    qtbot.waitUntil(lambda: win._link_state == "connected", timeout=TIMEOUT_MS)


def test_port_list_follows_the_injected_lister(qtbot, make_window):
    ports = [{"port": "/dev/ttyUSB0", "description": "FT232R USB UART"}]
    win = make_window(worker_kw={"port_lister": lambda: list(ports)})
    panel = win.connection_panel
    qtbot.waitUntil(lambda: panel.system_ports() == ["/dev/ttyUSB0"], timeout=TIMEOUT_MS)
    labels = [panel.port_combo.itemText(i) for i in range(panel.port_combo.count())]
    # the bundled virtual robots come first, then the system ports
    from irmap_gui.pipeline.sources import VIRTUAL_ROBOTS

    n = len(VIRTUAL_ROBOTS)
    from irmap_gui.pipeline.sources import VIRTUAL_URGS

    assert labels[:n] == list(VIRTUAL_ROBOTS.values()) and n == 6
    assert labels[n:n + len(VIRTUAL_URGS)] == ["Virtual URG-04LX — lecture room (with odometry)"]
    n += len(VIRTUAL_URGS)
    assert labels[n] == "/dev/ttyUSB0 — FT232R USB UART"
    ports.append({"port": "/dev/ttyACM0", "description": "n/a"})  # a device is plugged in
    win.commands.list_ports.emit()
    qtbot.waitUntil(lambda: panel.system_ports() == ["/dev/ttyACM0", "/dev/ttyUSB0"], timeout=TIMEOUT_MS)
    assert ("info", "Serial port appeared: /dev/ttyACM0") in win.message_log.messages()
    del ports[1:]  # ... and pulled out again
    win.connection_panel.rescan_button.click()
    qtbot.waitUntil(lambda: panel.system_ports() == ["/dev/ttyUSB0"], timeout=TIMEOUT_MS)
    assert ("info", "Serial port went away: /dev/ttyACM0") in win.message_log.messages()


def test_connect_to_the_virtual_robot_and_see_the_map_fill(qtbot, make_window, recordings_dir):
    win = make_window()
    win.connect_demo("lecture_room")
    _connected(qtbot, win)
    wait_scans(qtbot, win, 12)
    snap = win.snapshot
    assert snap.counts.sum() > 1000  # cells were observed
    assert (snap.log_odds < 0).sum() > 100 and (snap.log_odds > 0).sum() > 10  # free and occupied
    assert len(snap.trajectory) >= 12
    # the device told who it is
    qtbot.waitUntil(lambda: "PB9-01" in win.connection_panel.identity_label.text(), timeout=TIMEOUT_MS)
    # it is recorded as it arrives, and the file name is shown
    assert win.recording and win.recording_path.startswith(str(recordings_dir))
    assert "REC" in win.rec_label.text() and win.recording_path.split("/")[-1] in win.rec_label.text()
    on_disk = read_log(win.recording_path)
    assert sum(1 for r in on_disk.records if r.kind == "RX" and r.data.startswith(b"$SCAN")) >= 10


def test_drive_the_robot_and_see_the_pose_change(qtbot, make_window):
    win = make_window()
    win.connect_demo("lecture_room")
    _connected(qtbot, win)
    qtbot.waitUntil(lambda: win.drive_pad.active, timeout=TIMEOUT_MS)
    wait_scans(qtbot, win, 3)
    theta0 = win.snapshot.pose.theta_rad
    # turn left on the spot with the pad (held: the pad repeats the command)
    win.drive_pad.press("left")
    qtbot.waitUntil(lambda: _angle(win.snapshot.pose.theta_rad - theta0) > math.radians(25),
                    timeout=TIMEOUT_MS)
    win.drive_pad.release("left")
    # stopped: the heading settles
    xy = (win.snapshot.pose.x_cm, win.snapshot.pose.y_cm)
    k = win.snapshot.scan_index
    wait_scans(qtbot, win, k + 6)
    th1 = win.snapshot.pose.theta_rad
    wait_scans(qtbot, win, k + 9)
    assert abs(_angle(win.snapshot.pose.theta_rad - th1)) < math.radians(2)
    assert math.hypot(win.snapshot.pose.x_cm - xy[0], win.snapshot.pose.y_cm - xy[1]) < 10.0
    # and forward with the keyboard: W held, then released
    from PySide6.QtCore import Qt
    x0 = win.snapshot.pose
    win.map_view.setFocus()
    qtbot.keyPress(win.map_view, Qt.Key.Key_W)
    assert "forward" in win.drive_pad.held
    qtbot.waitUntil(lambda: math.hypot(win.snapshot.pose.x_cm - x0.x_cm,
                                       win.snapshot.pose.y_cm - x0.y_cm) > 20.0, timeout=TIMEOUT_MS)
    qtbot.keyRelease(win.map_view, Qt.Key.Key_W)
    assert not win.drive_pad.held
    # the commands went out and are in the log
    tx = [r.data for r in read_log(win.recording_path).records if r.kind == "TX"]
    assert any(t.startswith(b"$CMD,DRIVE,0,30000*") for t in tx)  # 30 deg/s turn limit
    assert any(t.startswith(b"$CMD,DRIVE,180,0*") for t in tx)    # 18 cm/s speed limit
    assert any(t.startswith(b"$CMD,HALT*") for t in tx)


def _angle(a):
    return abs((a + math.pi) % (2 * math.pi) - math.pi)


def test_pull_the_cable_mid_stream_and_put_it_back(qtbot, make_window, tmp_path):
    link = tmp_path / "robot"
    robot = start_pty("lecture_room", seed=1, speed=4.0, link=link)
    second = None
    try:
        win = make_window(worker_kw={"reconnect_interval_s": 0.2})
        win.connection_panel.select_port(f"serial:{link}")
        win.connection_panel.connect_button.click()
        _connected(qtbot, win)
        wait_scans(qtbot, win, 8)
        log_path = win.recording_path
        robot.stop()  # the cable is pulled
        qtbot.waitUntil(lambda: win._link_state in ("reconnecting", "disconnected"), timeout=TIMEOUT_MS)
        assert win.connection_panel.state in ("reconnecting", "lost")
        assert "Reconnecting" in win.link_label.text() or "Disconnected" in win.link_label.text()
        assert any("Disconnected" in t for _, t in win.message_log.messages())
        assert not win.drive_pad.active
        # everything received so far is on disk
        before = read_log(log_path)
        assert not before.problems
        assert before.records[-1].kind == "EV" and before.records[-1].data["event"] == "disconnected"
        n_before = sum(1 for r in before.records if r.kind == "RX" and r.data.startswith(b"$SCAN"))
        assert n_before >= 8
        # the device comes back on the same path: reconnected, same log
        second = start_pty("lecture_room", seed=2, speed=4.0, link=link)
        _connected(qtbot, win)
        k = win.snapshot.scan_index
        wait_scans(qtbot, win, k + 5)
        assert win.recording_path == log_path
        win.commands.close_port.emit()
        qtbot.waitUntil(lambda: not win.recording, timeout=TIMEOUT_MS)
        after = read_log(log_path)
        assert not after.problems
        events = [r.data["event"] for r in after.records if r.kind == "EV"]
        assert events[:4] == ["connected", "disconnected", "connected", "disconnected"]
        # nothing was lost: the log replays to the scans the window mapped
        qtbot.waitUntil(lambda: win._mode == "replay", timeout=TIMEOUT_MS)
        assert Replay(log_path).n_scans == win.replay_controls.n_scans
    finally:
        robot.stop()
        if second is not None:
            second.stop()


def test_a_port_that_cannot_be_opened_is_reported_once(qtbot, make_window, tmp_path):
    win = make_window()
    win.connection_panel.auto_reconnect_box.setChecked(False)
    missing = tmp_path / "no-such-port"
    win.connection_panel.select_port(f"serial:{missing}")
    win.connection_panel.connect_button.click()
    qtbot.waitUntil(lambda: any(str(missing) in t for _, t in win.message_log.messages()),
                    timeout=TIMEOUT_MS)
    qtbot.waitUntil(lambda: win._link_state == "disconnected", timeout=TIMEOUT_MS)
    errors = [t for lvl, t in win.message_log.messages() if lvl == "error"]
    assert len(errors) == 1 and str(missing) in errors[0]
    assert not win.recording  # nothing was left open
    assert win.connection_panel.connect_button.text() == "Connect"


def test_a_wrong_port_says_it_could_not_be_opened_and_leaves_no_log(qtbot, make_window, tmp_path,
                                                                   recordings_dir):
    """Auto-reconnect and record-on-connect on (the defaults): still no lost cable, no empty log."""
    win = make_window(worker_kw={"reconnect_interval_s": 0.2})
    assert win.connection_panel.auto_reconnect_box.isChecked()
    assert win.connection_panel.record_box.isChecked()
    missing = tmp_path / "ttyUSB9"
    win.connection_panel.select_port(f"serial:{missing}")
    win.connection_panel.connect_button.click()
    qtbot.waitUntil(lambda: win.connection_panel.state == "failed", timeout=TIMEOUT_MS)
    label = win.connection_panel.state_label.text()
    assert "Could not open the port" in label and str(missing) in label and "does not exist" in label
    assert "reconnecting" not in label.lower() and "Reconnecting" not in win.link_label.text()
    assert win._link_state == "disconnected"
    assert win.connection_panel.connect_button.text() == "Connect"
    assert win.windowTitle() == "irmap"
    assert not win.recording and "REC" not in win.rec_label.text()
    assert list(recordings_dir.glob("*.irlog*")) == []
    texts = [t for _, t in win.message_log.messages()]
    assert not any("recording" in t.lower() for t in texts), texts
    assert sum(str(missing) in t for t in texts) == 1


def test_the_record_toggle_starts_and_stops_a_log_shown_by_name(qtbot, make_window, recordings_dir):
    win = make_window()
    win.connection_panel.record_box.setChecked(False)  # record by hand this time
    win.connect_demo()
    _connected(qtbot, win)
    wait_scans(qtbot, win, 2)
    assert not win.recording and list(recordings_dir.glob("*.irlog")) == []
    win.act_record.trigger()
    qtbot.waitUntil(lambda: win.recording, timeout=TIMEOUT_MS)
    path = win.recording_path
    assert path.endswith(".irlog") and path.split("/")[-1] in win.rec_label.text()
    assert (recordings_dir / (path.split("/")[-1] + ".recording")).exists()  # open: recoverable
    k = win.snapshot.scan_index
    wait_scans(qtbot, win, k + 4)
    win.act_record.trigger()
    qtbot.waitUntil(lambda: not win.recording, timeout=TIMEOUT_MS)
    assert "REC" not in win.rec_label.text()
    assert not (recordings_dir / (path.split("/")[-1] + ".recording")).exists()
    recs = read_log(path).records
    assert not read_log(path).problems
    assert sum(1 for r in recs if r.kind == "RX" and r.data.startswith(b"$SCAN")) >= 3
    assert win.store.recent_files()[0] == str(Path(path).resolve())


def test_a_typed_port_marked_as_a_urg_connects_as_a_urg_with_its_odometry_port(qtbot):
    from irmap_gui.ui.connection_panel import ConnectionPanel

    panel = ConnectionPanel(virtual_robots={})
    qtbot.addWidget(panel)
    panel.select_port("serial:/dev/ttyACM0")
    # the project's own robot stays the default for a serial port
    assert panel.port_spec()["kind"] == "serial"
    assert not panel.odom_port_edit.isEnabled()
    panel.scanner_combo.setCurrentIndex(panel.scanner_combo.findData("urg"))
    assert panel.odom_port_edit.isEnabled()
    spec = panel.port_spec()
    assert (spec["kind"], spec["port"], spec["odom_port"], spec["sensor"]) == \
        ("urg", "/dev/ttyACM0", None, "urg-04lx")
    panel.odom_port_edit.setText(" /dev/ttyUSB0 ")
    with qtbot.waitSignal(panel.connect_requested, timeout=1000) as sig:
        panel.connect_button.click()
    assert sig.args[0]["kind"] == "urg" and sig.args[0]["odom_port"] == "/dev/ttyUSB0"
    assert sig.args[0]["baud"] == 115200          # the odometry port's framing
    assert not panel.scanner_combo.isEnabled() and not panel.odom_port_edit.isEnabled()
    panel.set_state("disconnected")
    assert panel.odom_port_edit.isEnabled()
