"""A CARMEN log, a bag and an MCAP file opened in the pipeline like a log: replay, seek, re-map,
save as a session (which keeps the scans as an .irlog and opens again)."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
import readers_data as rd  # noqa: E402

from irmap_gui.core.mapper import Mapper, MapperSettings  # noqa: E402
from irmap_gui.core.spec import PB9_01  # noqa: E402
from irmap_gui.pipeline import Pipeline  # noqa: E402
from irmap_gui.store.readers import open_log_file  # noqa: E402
from polling import wait_until  # noqa: E402

N = 25


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("p")
    run = rd.simulated_run(N, seed=2)
    return [rd.write_carmen(d / "run.log.gz", run, gz=True), rd.write_bag(d / "bag", run),
            rd.write_mcap(d / "run.mcap", run)]


def _straight(path, settings):
    log = open_log_file(path)
    m = Mapper(settings, spec=log.spec)
    for s in log.iter_scans():
        m.step(s.pose, s.ranges_cm, s.t_s)
    return m.grid


@pytest.mark.parametrize("which", [0, 1, 2])
def test_open_seek_remap_and_save_a_session(which, logs, tmp_path):
    path = logs[which]
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, publish_hz=1e6)
    p.open_log(path)
    events = p.take_events()
    opened = [e for e in events if e[0] == "log_opened"]
    assert opened and opened[0][1]["n_scans"] == N, events
    assert not [e for e in events if e[0] == "error_occurred"]
    assert p.spec.n_beams == rd.N_BEAMS
    p.set_speed(None)
    p.play(True)
    assert wait_until(lambda: p.position == N and p.idle, step=p.pump)
    np.testing.assert_array_equal(p.mapper.grid.log_odds,
                                  _straight(path, p.settings).log_odds)
    p.seek(10)
    assert wait_until(lambda: p.position == 10 and p.idle, step=p.pump)
    settings = MapperSettings(mapping="inverse", correction="raw")
    p.apply_settings(settings)
    assert wait_until(lambda: p.position == 10 and p.idle, step=p.pump)
    p.take_events()
    p.save_session(tmp_path / "s.irmap")
    saved = [e for e in p.take_events() if e[0] in ("session_saved", "error_occurred")]
    assert saved and saved[0][0] == "session_saved", saved
    p.close()

    q = Pipeline(spec=PB9_01, recordings_dir=tmp_path / "again", publish_hz=1e6)
    q.open_session(tmp_path / "s.irmap")
    assert wait_until(lambda: q.position == 10 and q.idle, step=q.pump)
    assert q.spec == p.spec and q.n_scans == N
    np.testing.assert_array_equal(q.mapper.grid.counts > 0, p.mapper.grid.counts > 0)
    # an .irlog that names no sensor afterwards is the app's PB9-01 again
    from short_logs import SAMPLE_LOG

    q.open_log(SAMPLE_LOG)
    assert q.spec.n_beams == 91 and q.n_scans > 100
    assert not [e for e in q.take_events() if e[0] == "error_occurred"]
    q.close()
