"""The main window: layout, shortcuts, settings re-map, crash recovery, closing."""

from __future__ import annotations

import json
import os
import threading

import numpy as np
import pytest
from PySide6.QtCore import QMimeData, QPointF, Qt, QUrl
from PySide6.QtGui import QDropEvent
from shiboken6 import Shiboken

from conftest import TIMEOUT_MS, straight_map, wait_scans
from irmap_gui.core.mapper import MapperSettings


def _opened(qtbot, win, path):
    win.open_log(path)
    qtbot.waitUntil(lambda: win.replay_controls.n_scans > 0 and win._log_path == str(path),
                    timeout=TIMEOUT_MS)


def _at(qtbot, win, k):
    qtbot.waitUntil(lambda: win.snapshot is not None and win.snapshot.scan_index == k
                    and not win.job_bar.isVisible(), timeout=TIMEOUT_MS)


def test_window_has_the_standard_shortcuts_and_docks(make_window):
    win = make_window()
    assert win.act_open.shortcut().toString() == "Ctrl+O"
    assert win.act_save.shortcut().toString() == "Ctrl+S"
    assert win.act_play.shortcut().toString() == "Space"
    assert win.act_step_back.shortcut().toString() == "Left"
    assert win.act_step_fwd.shortcut().toString() == "Right"
    assert win.act_fit.shortcut().toString() == "F"
    assert set(win.docks) == {"connection", "drive", "health", "scan", "settings", "messages"}
    menus = [a.text().replace("&", "") for a in win.menuBar().actions()]
    assert menus == ["File", "Device", "Replay", "View", "Tools", "Help"]
    file_items = [a.text().replace("&", "") for a in win.menuBar().actions()[0].menu().actions()]
    for item in ("Open Log…", "Open Session…", "Save Session", "Export…"):
        assert item in file_items
    tools = [a.text().replace("&", "") for a in win.menuBar().actions()[4].menu().actions()]
    assert tools == ["Calibrate…"]


def test_about_names_the_versions():
    import numpy
    import PySide6

    from irmap_gui import __version__
    from irmap_gui.ui.main_status import about_text

    text = about_text()
    assert f"irmap {__version__}" in text
    assert PySide6.__version__ in text and numpy.__version__ in text


def test_a_settings_change_remaps_the_loaded_log(qtbot, make_window, short_log):
    win = make_window()
    _opened(qtbot, win, short_log)
    win.seek(60)
    _at(qtbot, win, 60)
    np.testing.assert_array_equal(win.snapshot.log_odds, straight_map(short_log, 60).log_odds)
    # the user picks the fixed inverse model and a larger alpha
    panel = win.settings_panel
    panel.mapping.setCurrentIndex(panel.mapping.findData("inverse"))
    panel.alpha.setValue(0.3)
    qtbot.waitUntil(lambda: win.worker.settings.mapping == "inverse" and win.worker.settings.alpha == 0.3,
                    timeout=TIMEOUT_MS)
    want = straight_map(short_log, 60, MapperSettings(mapping="inverse", alpha=0.3))
    qtbot.waitUntil(lambda: np.array_equal(win.snapshot.log_odds, want.log_odds), timeout=TIMEOUT_MS)
    assert win.snapshot.scan_index == 60
    # and the settings are remembered
    assert win.store.mapper_settings()["mapping"] == "inverse"


def test_an_invalid_setting_is_shown_and_not_applied(qtbot, make_window):
    win = make_window()
    panel = win.settings_panel
    before = win.worker.settings
    panel.mount_x.setValue(150.0)
    panel.mount_y.setValue(150.0)  # 212 cm from the robot's centre: absurd
    s, err = panel.validated()
    assert s is None and "mount" in err
    assert err in panel.status_label.text()
    assert not panel._debounce.isActive()
    panel.mount_y.setValue(0.0)  # fixed: applied
    qtbot.waitUntil(lambda: win.worker.settings.mount is not None
                    and win.worker.settings.mount.x_cm == 150.0, timeout=TIMEOUT_MS)
    assert before.mount is None


def test_drop_a_log_on_the_window_opens_it(qtbot, make_window, short_log):
    win = make_window()
    mime = QMimeData()
    mime.setUrls([QUrl.fromLocalFile(str(short_log))])
    ev = QDropEvent(QPointF(10, 10), Qt.DropAction.CopyAction, mime, Qt.MouseButton.LeftButton,
                    Qt.KeyboardModifier.NoModifier)
    win.dropEvent(ev)
    qtbot.waitUntil(lambda: win.replay_controls.n_scans > 100, timeout=TIMEOUT_MS)
    assert win.store.recent_files()[0] == str(short_log.resolve())
    win._fill_recent_menu()
    assert short_log.name in [a.text() for a in win.recent_menu.actions()]


def test_open_from_the_menu_through_the_file_dialog(qtbot, make_window, short_log):
    from conftest import Dialogs

    dialogs = Dialogs()
    dialogs.answers.append(str(short_log))
    win = make_window(dialogs=dialogs)
    win.act_open.trigger()
    qtbot.waitUntil(lambda: win.replay_controls.n_scans > 100, timeout=TIMEOUT_MS)
    assert win.windowTitle().startswith(short_log.name)


def test_a_crashed_recording_is_offered_back(qtbot, make_window, recordings_dir, short_log):
    # a recording left open by a process that is gone
    log = recordings_dir / "irmap-20260101-120000.irlog"
    log.write_bytes(short_log.read_bytes())
    marker = recordings_dir / (log.name + ".recording")
    marker.write_text(json.dumps({"pid": 2 ** 22 + 12345, "started": "2026-01-01 12:00:00"}))
    offered = []

    def choose(found):
        offered.extend(found)
        return ("open", found[0])

    win = make_window(check_recovery=True, choose_recovery=choose)
    qtbot.waitUntil(lambda: win.replay_controls.n_scans > 100, timeout=TIMEOUT_MS)
    assert [f["path"] for f in offered] == [log]
    assert not marker.exists() and log.exists()
    assert win._log_path == str(log)


def test_closing_while_recording_asks_first(qtbot, make_window):
    asked = []
    answer = {"value": False}

    def confirm(title, text):
        asked.append(text)
        return answer["value"]

    win = make_window(confirm=confirm)
    win.connect_demo()
    qtbot.waitUntil(lambda: win.recording, timeout=TIMEOUT_MS)
    win.close()
    assert asked and "recording is in progress" in asked[0]
    assert win.isVisible() and win.worker_thread.isRunning()  # the user said no
    answer["value"] = True
    path = win.recording_path
    win.close()
    assert not win.isVisible()
    assert not win.worker_thread.isRunning()
    assert not os.path.exists(path + ".recording")  # closed cleanly: nothing to recover


def test_closing_the_window_stops_every_thread(qtbot, make_window, short_log):
    before = set(threading.enumerate())
    win = make_window()
    win.connect_demo()
    qtbot.waitUntil(lambda: win._link_state == "connected", timeout=TIMEOUT_MS)
    wait_scans(qtbot, win, 3)
    started = set(threading.enumerate()) - before
    assert any("irmap" in t.name for t in started)  # the link's reader, the virtual robot
    win.close()
    assert not win.worker_thread.isRunning()
    for t in started:
        t.join(timeout=5)
    assert [t.name for t in started if t.is_alive()] == []


def test_save_a_session_and_open_it_again(qtbot, make_window, short_log, tmp_path):
    from conftest import Dialogs

    dialogs = Dialogs()
    out = tmp_path / "run.irmap"
    dialogs.answers.append(str(out))
    win = make_window(dialogs=dialogs)
    _opened(qtbot, win, short_log)
    win.settings_panel.alpha.setValue(0.25)
    qtbot.waitUntil(lambda: win.worker.settings.alpha == 0.25, timeout=TIMEOUT_MS)
    win.seek(50)
    _at(qtbot, win, 50)
    win.act_save.trigger()
    qtbot.waitUntil(lambda: win._session_path == str(out), timeout=TIMEOUT_MS)
    assert out.exists()

    other = make_window()
    other.open_session(out)
    qtbot.waitUntil(lambda: other._session_path == str(out), timeout=TIMEOUT_MS)
    _at(qtbot, other, 50)
    assert other.worker.settings.alpha == 0.25 and other.settings_panel.alpha.value() == 0.25
    want = straight_map(short_log, 50, MapperSettings(alpha=0.25))
    np.testing.assert_array_equal(other.snapshot.log_odds, want.log_odds)


def test_export_and_calibrate_open_their_dialogs(qtbot, make_window, short_log):
    win = make_window()
    win.act_export.trigger()  # nothing to export yet: said so, no dialog
    assert any("Nothing to export" in t for _, t in win.message_log.messages())
    _opened(qtbot, win, short_log)
    win.seek(20)
    _at(qtbot, win, 20)
    win.act_export.trigger()
    qtbot.waitUntil(lambda: win.export_window.isVisible(), timeout=TIMEOUT_MS)
    win.export_window.reject()
    win.act_calibrate.trigger()
    qtbot.waitUntil(lambda: win.calibration_window.isVisible(), timeout=TIMEOUT_MS)
    win.calibration_window.reject()


def test_the_next_start_remembers_port_folder_layout_and_settings(qtbot, make_window, tmp_path, short_log):
    from irmap_gui.ui.settings_store import SettingsStore

    ini = tmp_path / "remember.ini"
    win = make_window(settings_store=SettingsStore(ini))
    win.connection_panel.select_port("virtual:calibration_rig")
    win._connect_requested(win.connection_panel.port_spec())  # remembered when used
    win.commands.close_port.emit()
    win.settings_panel.alpha.setValue(0.35)
    qtbot.waitUntil(lambda: win.worker.settings.alpha == 0.35, timeout=TIMEOUT_MS)
    _opened(qtbot, win, short_log)
    win.docks["messages"].hide()
    win.close()
    assert not win.worker_thread.isRunning()

    again = make_window(settings_store=SettingsStore(ini))
    assert again.connection_panel.current_port_key() == "virtual:calibration_rig"
    assert again.settings_panel.alpha.value() == 0.35 and again.worker.settings.alpha == 0.35
    assert again.store.last_folder() == str(short_log.parent)
    assert not again.docks["messages"].isVisible()


def test_a_restored_layout_leaves_no_stray_tab_bar_on_screen(qtbot, make_window, tmp_path):
    # restored before the window was shown, the layout of the docks kept the tab
    # bar of the default layout it replaced, drawn over the drive pad
    from PySide6.QtWidgets import QApplication, QTabBar

    from irmap_gui.ui.settings_store import SettingsStore

    def bars_over_the_drive_pad(win):
        drive = win.docks["drive"].geometry()
        return [b.geometry().getRect() for b in win.findChildren(QTabBar)
                if b.isVisible() and b.geometry().intersects(drive)]

    ini = tmp_path / "layout.ini"
    first = make_window(settings_store=SettingsStore(ini))
    assert bars_over_the_drive_pad(first) == []
    first.close()
    for _ in range(2):
        again = make_window(settings_store=SettingsStore(ini))
        assert again.docks["drive"].isVisible()
        assert bars_over_the_drive_pad(again) == []
        QApplication.processEvents()
        assert bars_over_the_drive_pad(again) == []
        again.close()


@pytest.mark.slow
def test_irmap_gui_replays_a_log_and_saves_a_screenshot(tmp_path, short_log):
    import subprocess
    import sys

    from PIL import Image

    png = tmp_path / "shot.png"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", IRMAP_NO_USER_SETTINGS="1",
               IRMAP_RECORDINGS_DIR=str(tmp_path / "rec"))
    out = subprocess.run([sys.executable, "-m", "irmap_gui.ui.app", "--replay", str(short_log),
                          "--speed", "max", "--screenshot", str(png), "--quit-after", "4",
                          "--size", "1280x800"], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    with Image.open(png) as im:
        assert im.size == (1280, 800)
        # not a blank grab: the map's colours are in it
        small = np.asarray(im.convert("RGB").resize((64, 40)))
        assert len({tuple(px) for px in small.reshape(-1, 3)}) > 20
    bad = subprocess.run([sys.executable, "-m", "irmap_gui.ui.app", "--screenshot", str(png)],
                         env=env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--quit-after" in bad.stderr
    missing = subprocess.run([sys.executable, "-m", "irmap_gui.ui.app", "--replay", str(tmp_path / "nope.irlog")],
                             env=env, capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and "nope.irlog" in missing.stderr


# --------------------------------------------------------------------------
# File ▸ Serve to Foxglove


def _foxglove_client_module():
    """The minimal RFC 6455 client of the server's own tests (no extra package)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "store" / "test_foxglove_live.py"
    spec = importlib.util.spec_from_file_location("_foxglove_ws_client", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _refused(port):
    import socket

    try:
        socket.create_connection(("127.0.0.1", port), timeout=2).close()
    except OSError:
        return True
    return False


def test_serve_to_foxglove_streams_the_windows_map_and_stops_on_close(qtbot, make_window, short_log):
    import json
    import struct

    from irmap_gui.store import export_mcap as X

    win = make_window(foxglove_port=0)
    file_menu = win.menuBar().actions()[0].menu().actions()
    assert win.act_foxglove in file_menu
    assert not win.act_foxglove.isChecked() and not win.foxglove.running  # off by default
    _opened(qtbot, win, short_log)
    win.seek(80)
    _at(qtbot, win, 80)
    with qtbot.waitSignal(win.foxglove.status_changed, timeout=TIMEOUT_MS):
        win.act_foxglove.setChecked(True)
    assert win.foxglove.running and win._foxglove_feeder is not None
    port = win.foxglove.server.port
    assert port > 0 and f"ws://127.0.0.1:{port}" in win.foxglove_label.text()
    assert win.foxglove_label.isVisibleTo(win)

    # a client subscribing to /map while the replay is paused gets the window's map
    client = _foxglove_client_module()
    ws = client.MiniWS(port)
    try:
        got = client._text_messages(ws, {"serverInfo", "advertise"})
        channels = {c["topic"]: c for m in got["advertise"] for c in m["channels"]}
        ws.send_text(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 3, "channelId": channels[X.TOPIC_MAP]["id"]}]}))
        import select

        for _ in range(50):
            # the window publishes from its redraw timer: keep its event loop running
            qtbot.waitUntil(lambda: bool(select.select([ws.sock], [], [], 0)[0]), timeout=TIMEOUT_MS)
            op, payload = ws.recv()
            if op == 2:
                break
        assert op == 2 and payload[0] == 0x01
        sub_id, log_time = struct.unpack_from("<IQ", payload, 1)
        snap = win.snapshot
        assert sub_id == 3 and snap.scan_index == 80
        want = X.grid_message(snap.probability(), snap.cell_cm, snap.x0_cm, snap.y0_cm, log_time)
        assert payload[13:] == want.encode()
    finally:
        ws.close()

    with qtbot.waitSignal(win.foxglove.status_changed, timeout=TIMEOUT_MS) as b:
        win.act_foxglove.setChecked(False)
    assert "stopped" in b.args[0] and not win.foxglove.running and win._foxglove_feeder is None
    qtbot.waitUntil(lambda: _refused(port), timeout=TIMEOUT_MS)
    assert not win.foxglove_label.isVisibleTo(win)
    assert win.message_log.messages()[-1] == ("info", "Foxglove server stopped")

    # on again, then closing the window stops it
    win.act_foxglove.setChecked(True)
    assert win.foxglove.running
    port = win.foxglove.server.port
    assert not _refused(port)
    feeder = win._foxglove_feeder
    win.close()
    assert not win.foxglove.running and not feeder._thread.is_alive()
    qtbot.waitUntil(lambda: _refused(port), timeout=TIMEOUT_MS)


def test_a_port_in_use_for_foxglove_is_reported_and_unchecked(qtbot, make_window):
    import socket

    blocker = socket.socket()
    blocker.bind(("127.0.0.1", 0))
    blocker.listen(1)
    try:
        port = blocker.getsockname()[1]
        win = make_window(foxglove_port=port)
        assert f"ws://127.0.0.1:{port}" in win.act_foxglove.text()
        win.act_foxglove.setChecked(True)
        assert not win.act_foxglove.isChecked() and not win.foxglove.running
        assert win._foxglove_feeder is None
        errors = [t for lvl, t in win.message_log.messages() if lvl == "error"]
        assert len(errors) == 1 and str(port) in errors[0]
    finally:
        blocker.close()


# --------------------------------------------------------------------------
# File ▸ Open Calibration…


def _calibration_file(tmp_path):
    """A calibration fitted by the core from readings of the paper's sensor (inverse eq. 2, eq. 1)."""
    from irmap_gui.core.calibration import CalibrationTable, fit_calibration
    from irmap_gui.core.corrector import PAPER_CORRECTOR
    from irmap_gui.core.spec import PB9_01

    true = np.arange(20.0, 301.0, 20.0)
    rng = np.random.default_rng(11)
    readings = []
    for d in true:
        mean = PAPER_CORRECTOR.inverse_m(d / 100.0) * 100.0
        readings.append(np.round(mean + rng.normal(0.0, float(PB9_01.sigma_cm(mean)), 40), 1))
    cal, _ = fit_calibration(CalibrationTable.from_readings(true, readings), readings, restarts=1)
    return cal, cal.save(tmp_path / "bench.json")


def test_open_a_calibration_shows_its_figures_and_applies_it(qtbot, make_window, tmp_path):
    from conftest import Dialogs
    from PySide6.QtWidgets import QDialogButtonBox

    cal, path = _calibration_file(tmp_path)
    dialogs = Dialogs()
    dialogs.answers.append(str(path))
    win = make_window(dialogs=dialogs)
    assert win.settings_panel.calibration is None  # the paper's network
    assert not win.settings_panel.figures_button.isEnabled()
    win.act_open_calibration.trigger()
    viewer = win.calibration_viewer
    assert viewer.isVisible() and "bench.json" in viewer.windowTitle()
    _, y = viewer.characteristics.fig3a.means.getData()
    np.testing.assert_allclose(y, cal.table.means_cm)
    # only looking changes nothing
    assert win.settings_panel.calibration is None and win.store.calibration_path() == ""
    apply = viewer.findChild(QDialogButtonBox).button(QDialogButtonBox.StandardButton.Apply)
    assert apply.text() == "Apply to the Mapper"
    apply.click()
    shown = viewer.calibration
    # the worker maps with the very calibration shown
    qtbot.waitUntil(lambda: win.worker.corrector is shown.corrector, timeout=TIMEOUT_MS)
    # the viewer closed (and, deleted on close, may already be gone)
    assert not Shiboken.isValid(viewer) or not viewer.isVisible()
    assert win.settings_panel.calibration_path == str(path)
    assert win.store.calibration_path() == str(path)
    assert tuple(win.settings_panel.spec().sigma_coeffs) == tuple(cal.sigma_coeffs)
    # the dock's Figures… shows the calibration in use
    assert win.settings_panel.figures_button.isEnabled()
    win.settings_panel.figures_button.click()
    again = win.calibration_viewer
    assert again.isVisible() and again.calibration is shown
    assert not again.apply_button.isVisibleTo(again)


def test_a_damaged_calibration_file_is_reported_once_and_changes_nothing(qtbot, make_window, tmp_path):
    cal, path = _calibration_file(tmp_path)
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    win = make_window()
    win.settings_panel.set_calibration(cal, "bench (in use)")
    before = win.settings_panel.calibration
    win.calibration_viewer = None
    assert win.open_calibration(path) is None
    assert win.open_calibration(path) is None  # again: the same line counts up
    errors = [t for lvl, t in win.message_log.messages() if lvl == "error"]
    assert len(errors) == 1 and str(path) in errors[0]
    tree = win.message_log.tree
    rows = [tree.topLevelItem(i).text(2) for i in range(tree.topLevelItemCount())]
    assert [r for r in rows if str(path) in r] == [errors[0] + "  (×2)"]
    assert win.settings_panel.calibration is before and win.calibration_viewer is None


# --------------------------------------------------------------------------
# polish: one set of view controls, the hover read-out, the ground truth


def test_fit_and_follow_live_next_to_the_map_with_their_keys(qtbot, make_window):
    win = make_window()
    assert win.act_fit not in win.toolbar.actions() and win.act_follow not in win.toolbar.actions()
    assert win.map_view.fit_button.isVisibleTo(win) and win.map_view.follow_box.isVisibleTo(win)
    assert win.act_fit.shortcut().toString() == "F"
    assert win.act_follow.shortcut().toString() == "Ctrl+F"
    view = [a for a in win.menuBar().actions()[3].menu().actions()]
    assert win.act_fit in view and win.act_follow in view
    win.act_follow.trigger()
    assert win.map_view.follow_box.isChecked()
    win.map_view.follow_box.setChecked(False)
    assert not win.act_follow.isChecked()


def test_the_status_bar_reads_out_the_cell_under_the_mouse(qtbot, make_window, short_log):
    win = make_window()
    _opened(qtbot, win, short_log)
    win.seek(50)
    _at(qtbot, win, 50)
    snap = win.snapshot
    counts = np.asarray(snap.counts)
    row, col = np.argwhere(counts == counts.max())[0]
    x = snap.x0_cm + col * snap.cell_cm
    y = snap.y0_cm - row * snap.cell_cm
    win.map_view.hovered.emit(win.map_view.readout_at(x, y))
    p = 1.0 / (1.0 + np.exp(-snap.log_odds[row, col]))
    text = win.cursor_label.text()
    assert f"cell ({row}, {col})" in text and f"n {counts.max()}" in text and f"p {p:.2f}" in text
    assert f"x {x:7.1f}" in text
    win.map_view.hovered.emit(win.map_view.readout_at(snap.x0_cm - 1e4, y))
    assert "outside the map" in win.cursor_label.text()


def test_a_logs_ground_truth_beside_it_is_offered(qtbot, make_window, short_log, tmp_path):
    import shutil

    from conftest import REPO
    from irmap_gui.device.world import GroundTruth

    log = tmp_path / "room.irlog"
    shutil.copy(short_log, log)
    shutil.copy(REPO / "sample_logs" / "lecture_room.truth.npz", tmp_path / "room.truth.npz")
    win = make_window()
    box = win.map_view.truth_box
    assert not box.isEnabled()
    _opened(qtbot, win, log)
    qtbot.waitUntil(box.isEnabled, timeout=TIMEOUT_MS)
    box.setChecked(True)
    truth = GroundTruth.load(tmp_path / "room.truth.npz")
    assert win.map_view.truth_image.isVisible()
    assert win.map_view.truth_image.image.shape[:2] == truth.occupied.shape
    # a log without one: the overlay goes
    _opened(qtbot, win, short_log)
    assert not box.isEnabled() and not win.map_view.truth_image.isVisible()
    # a damaged one is named, and the map is shown without it
    (tmp_path / "room.truth.npz").write_bytes(b"not a zip")
    _opened(qtbot, win, log)
    qtbot.waitUntil(lambda: any("room.truth.npz" in t for _, t in win.message_log.messages()
                                if _ == "warning"), timeout=TIMEOUT_MS)
    assert not box.isEnabled()


def test_after_a_fast_replay_the_scan_view_shows_the_last_scan(qtbot, make_window, short_log):
    from irmap_gui.store.replay import Replay

    replay = Replay(short_log)
    last = list(replay.iter_scans(replay.n_scans - 1, replay.n_scans))[0]
    win = make_window()
    _opened(qtbot, win, short_log)
    win.replay_controls.set_speed(None)  # as fast as possible: the scan view is rate-limited
    win.toggle_play()
    _at(qtbot, win, replay.n_scans)
    # the newest scan waits for its turn instead of being skipped
    qtbot.waitUntil(lambda: win.scan_view._beams is not None and np.array_equal(
        win.scan_view._beams[1], last.ranges_cm, equal_nan=True), timeout=TIMEOUT_MS)


def _dilated(mask):
    """Cells within one cell (4-neighbourhood) of a True cell."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    return out


def test_the_virtual_robots_world_is_the_ground_truth_of_the_demo(qtbot, make_window):
    win = make_window()
    box = win.map_view.truth_box
    win.connect_demo()
    qtbot.waitUntil(box.isEnabled, timeout=TIMEOUT_MS)
    wait_scans(qtbot, win, 25)
    box.setChecked(True)
    assert win.map_view.truth_image.isVisible()
    # the truth is in the map's frame: the surely occupied cells of the map
    # fall, through the truth's own grid frame, on its occupied cells
    snap = win.snapshot
    truth = win.truth
    rows, cols = np.nonzero(snap.probability() > 0.9)
    assert len(rows) > 20
    x = snap.x0_cm + cols * snap.cell_cm
    y = snap.y0_cm - rows * snap.cell_cm
    tr = np.rint((truth.y0_cm - y) / truth.cell_cm).astype(int)
    tc = np.rint((x - truth.x0_cm) / truth.cell_cm).astype(int)
    h, w = truth.occupied.shape
    assert tr.min() >= 0 and tc.min() >= 0 and tr.max() < h and tc.max() < w
    assert _dilated(truth.occupied)[tr, tc].mean() > 0.9


# --------------------------------------------------------------------------
# the views behind a protocol


class _Sig:
    """A signal stand-in: keeps its slots."""

    def __init__(self):
        self.slots = []

    def connect(self, slot):
        self.slots.append(slot)


def _fake_views():
    from PySide6.QtWidgets import QGraphicsView, QWidget

    class FakeBox:
        def __init__(self):
            self.sigRangeChangedManually = _Sig()
            self.sigPannedByUser = _Sig()

    class FakeMapView(QWidget):
        """Only what views.MapViewLike asks for: it records the window's calls."""

        def __init__(self, parent):
            super().__init__(parent)
            self.hovered, self.follow_changed, self.layer_changed = _Sig(), _Sig(), _Sig()
            self.view_box = FakeBox()
            self.graphics = QGraphicsView(self)
            self.calls = []

        def set_snapshot(self, snapshot):
            self.calls.append(("snapshot", snapshot.scan_index))

        def fit(self):
            self.calls.append(("fit",))

        def set_follow(self, on):
            self.calls.append(("follow", on))

        def set_layer(self, name):
            self.calls.append(("layer", name))

        def set_truth(self, truth):
            self.calls.append(("truth", truth))

        def clear(self):
            self.calls.append(("clear",))

    class FakeScanView(QWidget):
        def __init__(self, parent):
            super().__init__(parent)
            self.scans = 0

        def set_scan(self, raw_cm, corrected_cm, angles_rad, min_cm, max_cm, correction="nn"):
            self.scans += 1

        def clear(self):
            pass

    return FakeMapView, FakeScanView


def test_the_window_drives_any_view_that_has_the_protocol(qtbot, make_window, short_log):
    FakeMapView, FakeScanView = _fake_views()
    win = make_window(map_view_factory=FakeMapView, scan_view_factory=FakeScanView)
    mv = win.map_view
    assert mv.hovered.slots and mv.view_box.sigRangeChangedManually.slots
    win.replay_controls.set_speed(16.0)  # the views' calls are what is checked, not the pace
    win.open_log(short_log, play=True)
    qtbot.waitUntil(lambda: ("snapshot", 120) in mv.calls, timeout=TIMEOUT_MS)
    assert ("clear",) in mv.calls and ("truth", None) in mv.calls
    win.act_follow.setChecked(True)
    win.layer_actions["counts"].trigger()
    assert ("follow", True) in mv.calls and ("layer", "counts") in mv.calls
    qtbot.waitUntil(lambda: win.scan_view.scans > 0, timeout=TIMEOUT_MS)


def test_a_view_without_the_protocol_is_refused_by_name(make_window):
    import pytest
    from PySide6.QtWidgets import QWidget

    from irmap_gui.ui.views import MapViewLike, ScanViewLike

    real = make_window()  # the real views have it
    assert isinstance(real.map_view, MapViewLike) and isinstance(real.scan_view, ScanViewLike)

    with pytest.raises(TypeError, match=r"map view \(QWidget\) is not a MapViewLike: it has no .*set_snapshot"):
        make_window(map_view_factory=lambda parent: QWidget(parent))
