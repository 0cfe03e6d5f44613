"""Opening a session whose raw log cannot re-make its map: a warning, the stored map, no re-map."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from irmap_gui.core.mapper import MapperSettings
from irmap_gui.core.spec import PB9_01
from irmap_gui.pipeline import Pipeline
from irmap_gui.store.session import load_session, save_session
from short_logs import SAMPLE_LOG


def _pump_idle(p: Pipeline, limit: int = 2000) -> None:
    for _ in range(limit):
        p.pump(deadline=float("inf"))
        if p.idle:
            return
    raise AssertionError("the pipeline did not settle")


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sess")
    p = Pipeline(MapperSettings(alpha=0.3), spec=PB9_01, recordings_dir=tmp / "rec")
    p.open_log(SAMPLE_LOG)
    p.seek(40)
    for _ in range(2000):
        p.pump(deadline=float("inf"))
        if p.idle and p.position == 40:
            break
    p.save_session(tmp / "s.irmap")
    assert any(e[0] == "session_saved" for e in p.take_events())
    p.close()
    return tmp / "s.irmap"


@pytest.mark.parametrize("log", [b"", b"hello, not a log\n", b"#irlog 1 {}\n"])
def test_a_session_without_a_usable_log_shows_its_stored_map_and_a_warning(tmp_path, saved, log):
    stored = dataclasses.replace(load_session(saved), log_bytes=log)
    path = save_session(tmp_path / "nolog.irmap", stored)
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path / "rec")
    p.open_session(path)
    _pump_idle(p)
    events = p.take_events()
    warnings = [e[2] for e in events if e[0] == "message_logged" and e[1] == "warning"]
    assert len(warnings) == 1 and str(path) in warnings[0] and "kept as saved" in warnings[0]
    assert not [e for e in events if e[0] == "error_occurred"], events
    assert not [e for e in events if e[0] in ("log_opened", "job_progress")]  # nothing re-mapped
    loaded = [e[1] for e in events if e[0] == "session_loaded"]
    assert loaded and loaded[0]["warning"] == warnings[0]
    assert p.settings.alpha == 0.3 and p.mode == "idle" and p.stored_map_only
    np.testing.assert_array_equal(p.mapper.grid.log_odds, stored.log_odds)
    np.testing.assert_array_equal(p.mapper.grid.counts, stored.counts)
    patch = p.take_patch()
    assert patch is not None and patch.grid_changed
    np.testing.assert_array_equal(patch.log_odds, stored.log_odds)
    # no log was copied out for a replay
    assert not list((tmp_path / "rec").glob("*.session.irlog"))
    # new settings cannot re-make the map: it stays, and the user is told
    p.apply_settings(MapperSettings(alpha=0.2))
    _pump_idle(p)
    np.testing.assert_array_equal(p.mapper.grid.log_odds, stored.log_odds)
    assert any(e[0] == "message_logged" and "kept as the session saved it" in e[2]
               for e in p.take_events())
    # a log opened afterwards maps as usual
    p.open_log(SAMPLE_LOG)
    assert not p.stored_map_only and p.mode == "replay"
    p.close()


def test_a_session_with_its_log_has_no_warning(tmp_path, saved):
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path / "rec")
    p.open_session(saved)
    _pump_idle(p)
    events = p.take_events()
    assert not [e for e in events if e[0] == "message_logged" and e[1] == "warning"]
    assert [e[1]["warning"] for e in events if e[0] == "session_loaded"] == [None]
    assert p.mode == "replay" and p.position == 40 and not p.stored_map_only
    p.close()
