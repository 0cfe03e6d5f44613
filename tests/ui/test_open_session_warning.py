"""The app's Open Session on a session whose log cannot re-make its map: the warning shown, the stored map kept."""

from __future__ import annotations

import dataclasses

import numpy as np

from conftest import TIMEOUT_MS


def test_open_session_with_an_empty_log_shows_the_warning_and_the_stored_map(qtbot, make_window, tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "store"))
    from session_helpers import make_session

    from irmap_gui.store.session import save_session

    stored = dataclasses.replace(make_session(seed=3), log_bytes=b"")
    path = save_session(tmp_path / "empty_log.irmap", stored)
    win = make_window()
    win.open_session(path)
    qtbot.waitUntil(lambda: win._session_path == str(path), timeout=TIMEOUT_MS)
    qtbot.waitUntil(lambda: win.snapshot is not None
                    and win.snapshot.log_odds.shape == stored.log_odds.shape, timeout=TIMEOUT_MS)
    np.testing.assert_array_equal(win.snapshot.log_odds, stored.log_odds)
    messages = win.message_log.messages()
    warnings = [t for level, t in messages if level == "warning"]
    assert any(str(path) in t and "raw log is empty" in t for t in warnings), messages
    assert not [t for level, t in messages if level == "error"], messages
    assert any("its map as saved" in t for _, t in messages)
    assert win.replay_controls.n_scans == 0  # nothing to replay
