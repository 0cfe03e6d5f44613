"""The mapping worker: patches and the GUI's mirror, checkpoints, stopping, recordings."""

from __future__ import annotations

import json
import random

import numpy as np
from PySide6.QtCore import QThread

from conftest import SAMPLE_LOG, TIMEOUT_MS, straight_map
from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.replay_mapper import CheckpointedMapper
from irmap_gui.store.replay import Replay
from irmap_gui.ui.worker import (
    MapMirror, MappingWorker, ReplaySource, Recorder, find_unsaved_recordings,
)


def _pump_until(worker, cond, limit=100000):
    for _ in range(limit):
        if cond():
            return
        worker._pump()
    raise AssertionError("the worker did not get there")


def test_the_mirror_follows_the_grid_whatever_patches_the_gui_takes(qapp, tmp_path, short_log):
    """Patches merge in the one-slot mailbox; a GUI that takes them at random
    moments still ends with the worker's grid, bit for bit."""
    # publish after every pump, one scan or so per pump
    worker = MappingWorker(recordings_dir=tmp_path, publish_hz=1e6, slice_s=1e-5)
    worker.do_open_log(short_log)
    worker.do_set_speed(None)
    worker.do_play(True)
    mirror = MapMirror()
    rng = random.Random(7)
    took = 0
    sizes = []
    while worker._cm.position < len(worker._source) or worker._mailbox is not None:
        worker._pump()
        if rng.random() < 0.3:
            p = worker.take_patch()
            if p is not None:
                took += 1
                sizes.append(p.log_odds.size)
                mirror.apply(p)
    worker._publish(force=True)
    p = worker.take_patch()
    if p is not None:
        mirror.apply(p)
    g = worker.mapper.grid
    np.testing.assert_array_equal(mirror.log_odds, g.log_odds)
    np.testing.assert_array_equal(mirror.counts, g.counts)
    np.testing.assert_array_equal(g.log_odds, straight_map(short_log).log_odds)
    assert took > 5
    # only the first patch (the new grid) is whole; the rest are the changed regions
    H, W = g.log_odds.shape
    assert sizes[0] == H * W and max(sizes[1:]) < H * W / 4
    worker.do_shutdown()


def test_a_big_map_is_not_copied_per_frame(qapp, tmp_path, short_log):
    """2001 x 2001 cells (100 m at 5 cm): patches carry the changed region only."""
    settings = MapperSettings(size_cm=10000.0, origin_cm=(-5000.0, 5000.0))
    worker = MappingWorker(settings, recordings_dir=tmp_path, publish_hz=1e6)
    worker.do_open_log(short_log)
    worker.do_seek(40)
    _pump_until(worker, lambda: worker._cm.position == 40)
    first = worker.take_patch()
    assert first.grid_shape == (2001, 2001)
    worker.do_step(1)
    _pump_until(worker, lambda: worker._cm.position == 41)
    worker._publish(force=True)
    p = worker.take_patch()
    assert not p.grid_changed and 0 < p.log_odds.size <= 200 * 200
    worker.do_shutdown()


def test_checkpoints_stay_within_their_memory_budget_and_seek_exactly(short_log):
    replay = Replay(short_log)
    # checkpoints hold the mapped box only: the whole log's is the largest
    last = straight_map(short_log, len(replay))
    rows, cols = np.nonzero(last.counts)
    per = (np.ptp(rows) + 1) * (np.ptp(cols) + 1) * (last.log_odds.itemsize + last.counts.itemsize)
    assert per < last.log_odds.nbytes + last.counts.nbytes
    cm = CheckpointedMapper(Mapper, ReplaySource(replay), interval=10, budget_bytes=int(per * 2.5))
    cm.seek(len(replay))
    assert cm.checkpoint_bytes <= per * 2.5 + 1
    assert cm.interval > 10 and all(p % cm.interval == 0 for p in cm.checkpoint_positions)
    for k in (95, 17, 60, 3):
        cm.seek(k)
        np.testing.assert_array_equal(cm.mapper.grid.log_odds, straight_map(short_log, k).log_odds)
        np.testing.assert_array_equal(cm.mapper.grid.counts, straight_map(short_log, k).counts)


def test_the_worker_stops_on_its_event_in_the_middle_of_a_remap(qtbot, tmp_path):
    worker = MappingWorker(recordings_dir=tmp_path)
    thread = QThread()
    worker.moveToThread(thread)
    thread.started.connect(worker.start)
    worker.finished.connect(thread.quit)
    thread.start()
    try:
        from irmap_gui.ui.worker import WorkerCommands

        cmds = WorkerCommands()
        worker.connect_commands(cmds)
        cmds.open_log.emit(SAMPLE_LOG)
        cmds.seek.emit(635)  # a long job: map the whole log
        qtbot.waitUntil(lambda: worker._cm.position > 20, timeout=TIMEOUT_MS)
        worker.request_stop()
        assert thread.wait(TIMEOUT_MS)
        assert worker._cm.position < 635  # it stopped part-way, on the event
    finally:
        worker.request_stop()
        thread.quit()
        thread.wait(TIMEOUT_MS)


def test_unsaved_recordings_are_found_by_their_markers(tmp_path):
    rec = Recorder(tmp_path / "a.irlog", port="/dev/ttyUSB0")
    rec.rx(b"$ODO,0,0,0,0,0,0*0000\r\n", 1.0)
    assert find_unsaved_recordings(tmp_path) == []  # ours, still open
    # a recording of a process that died
    dead = tmp_path / "b.irlog"
    dead.write_bytes(b"#irlog 1 {}\n")
    (tmp_path / "b.irlog.recording").write_text(json.dumps({"pid": 2 ** 22 + 4321, "started": "then"}))
    found = find_unsaved_recordings(tmp_path)
    assert [f["path"] for f in found] == [dead] and found[0]["started"] == "then"
    rec.close()
    assert not (tmp_path / "a.irlog.recording").exists()
    assert (tmp_path / "a.irlog").read_bytes().count(b"\n") == 2


class _BrokenCorrector:
    """A corrector whose every use fails (a bug in a trained network, say)."""

    def correct_cm(self, reading_cm):
        raise RuntimeError("corrector exploded")

    def __call__(self, reading_m):
        raise RuntimeError("corrector exploded")


def test_a_failing_mapper_is_reported_once_and_the_worker_goes_on(qtbot, make_window, short_log):
    from irmap_gui.core.corrector import PAPER_CORRECTOR

    win = make_window()
    win.commands.apply_settings.emit(win.worker.settings, _BrokenCorrector(), None)
    win.open_log(short_log)
    qtbot.waitUntil(lambda: win.replay_controls.n_scans > 0, timeout=TIMEOUT_MS)
    win.seek(30)
    qtbot.waitUntil(lambda: any("corrector exploded" in t for _, t in win.message_log.messages()),
                    timeout=TIMEOUT_MS)
    errors = [t for lvl, t in win.message_log.messages() if lvl == "error"]
    assert len(errors) == 1 and "mapping failed at scan" in errors[0]
    # the worker is alive: the paper's corrector maps the log again
    win.commands.apply_settings.emit(win.worker.settings, PAPER_CORRECTOR, None)
    win.seek(30)
    qtbot.waitUntil(lambda: win.snapshot is not None and win.snapshot.scan_index == 30
                    and win.snapshot.counts.sum() > 0, timeout=TIMEOUT_MS)


class _CountingReplay:
    """A real log's Replay that counts the scans it decodes."""

    def __init__(self, path):
        self._replay = Replay(path)
        self.path = path
        self.n_scans = self._replay.n_scans
        self.scan_host_times = self._replay.scan_host_times
        self.decoded = 0

    def iter_scans(self, start=0, stop=None):
        for s in self._replay.iter_scans(start, stop):
            self.decoded += 1
            yield s


def test_a_remap_and_a_seek_decode_no_scan_twice(short_log):
    replay = _CountingReplay(short_log)
    n = replay.n_scans
    source = ReplaySource(replay)
    cm = CheckpointedMapper(Mapper, source, interval=10)
    cm.seek(n)
    assert replay.decoded == n
    first = [source.scan(i) for i in range(n)]
    cm.reset()  # new settings: everything is mapped again
    cm.seek(n)
    for k in (57, 3, 99):
        cm.seek(k)
    assert replay.decoded == n  # all from the decoded scans
    assert all(source.scan(i) is first[i] for i in range(n))
    np.testing.assert_array_equal(cm.mapper.grid.log_odds, straight_map(short_log, 99).log_odds)
    # beyond the kept scans, the log is read again, in order and correctly
    few = ReplaySource(_CountingReplay(short_log), cache_scans=20)
    for i in list(range(n)) + list(range(n)):
        s = few.scan(i)
        np.testing.assert_array_equal(s.ranges_cm, first[i].ranges_cm)
        assert s.seq == first[i].seq
    assert few.replay.decoded == n + (n - 20)
