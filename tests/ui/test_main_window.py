"""The main window: layout, shortcuts, settings re-map, crash recovery, closing."""

from __future__ import annotations

import json
import os
import threading

import numpy as np
import pytest
from PySide6.QtCore import QMimeData, QPointF, Qt, QUrl
from PySide6.QtGui import QDropEvent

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
    from irmap_gui.ui.main_window import about_text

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
