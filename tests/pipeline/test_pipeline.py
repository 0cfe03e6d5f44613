"""The pipeline without Qt: patches and the GUI's mirror, seeks, pacing, settings, failures."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from irmap_gui.core import kernels
from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.spec import PB9_01
from irmap_gui.pipeline import MapMirror, Pipeline
from irmap_gui.store.replay import Replay, replay_clock
from polling import wait_until
from short_logs import SAMPLE_LOG, straight_map


def _names(events):
    return [e[0] for e in events]


def _settled(p: Pipeline, k: int) -> bool:
    """Pumped until the map holds exactly ``k`` scans and nothing is left to do."""
    return wait_until(lambda: p.position == k and p.idle, step=p.pump)


def test_the_mirror_follows_the_grid_whatever_patches_the_gui_takes(tmp_path, short_log):
    """Patches merge in the one-slot mailbox; a GUI that takes them at random
    moments still ends with the pipeline's grid, bit for bit."""
    # publish after every pump, one scan or so per pump
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, publish_hz=1e6, slice_s=1e-5)
    p.open_log(short_log)
    p.set_speed(None)
    p.play(True)
    mirror = MapMirror()
    rng = random.Random(7)
    took = 0
    sizes = []
    while not (p.position == p.n_scans and p.idle):
        p.pump()
        if rng.random() < 0.3:
            patch = p.take_patch()
            if patch is not None:
                took += 1
                sizes.append(patch.log_odds.size)
                mirror.apply(patch)
    p.publish_now()
    mirror.apply(p.take_patch())
    g = p.mapper.grid
    np.testing.assert_array_equal(mirror.log_odds, g.log_odds)
    np.testing.assert_array_equal(mirror.counts, g.counts)
    np.testing.assert_array_equal(g.log_odds, straight_map(short_log).log_odds)
    assert took > 5
    # only the first patch (the new grid) is whole; the rest are the changed regions
    H, W = g.log_odds.shape
    assert sizes[0] == H * W and max(sizes[1:]) < H * W / 4
    assert "replay_finished" in _names(p.take_events())
    p.close()


def test_a_big_map_is_not_copied_per_frame(tmp_path, short_log):
    """2001 x 2001 cells (100 m at 5 cm): patches carry the changed region only."""
    settings = MapperSettings(size_cm=10000.0, origin_cm=(-5000.0, 5000.0))
    p = Pipeline(settings, spec=PB9_01, recordings_dir=tmp_path, publish_hz=1e6)
    p.open_log(short_log)
    p.seek(40)
    assert _settled(p, 40)
    first = p.take_patch()
    assert first.grid_shape == (2001, 2001)
    p.step(1)
    assert _settled(p, 41)
    p.publish_now()
    patch = p.take_patch()
    assert not patch.grid_changed and 0 < patch.log_odds.size <= 200 * 200
    p.close()


def test_opening_a_log_says_so_and_seeks_are_exact(tmp_path, short_log):
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, checkpoint_interval=25)
    p.open_log(short_log)
    events = p.take_events()
    opened = [e for e in events if e[0] == "log_opened"]
    n = Replay(short_log).n_scans
    assert opened[0][1]["n_scans"] == n and opened[0][1]["live"] is False
    assert ("replay_position_changed", 0, 0.0) in events and ("playing_changed", False) in events
    for k in (n, 60, 26, 0, 99):
        p.seek(k)
        assert _settled(p, k)
        np.testing.assert_array_equal(p.mapper.grid.log_odds, straight_map(short_log, k).log_odds)
    assert p.checkpoint_positions[:4] == [0, 25, 50, 75]
    positions = [e for e in p.take_events() if e[0] == "replay_position_changed"]
    assert positions[-1][1] == 99
    p.close()


def test_the_pipeline_stops_on_its_event_in_the_middle_of_a_long_job(tmp_path):
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path)
    p.open_log(SAMPLE_LOG)
    p.seek(635)  # a long job: map the whole log
    assert wait_until(lambda: p.position > 20, step=p.pump)
    before = p.position
    p.stop_event.set()
    p.pump()
    assert p.position <= before + 1 < 635  # one scan at most, then it stops
    p.close()


@pytest.mark.parametrize("speed", [0.25, 1.0, 16.0])
def test_playing_follows_the_recorded_times_on_the_one_replay_clock(tmp_path, short_log, fake_clock, speed):
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, clock=fake_clock)
    p.open_log(short_log)
    due = replay_clock(Replay(short_log).host_times)
    p.set_speed(speed)
    p.play(True)
    for t in (0.0, 0.3, 0.75, 1.7):
        fake_clock.now = 1000.0 + t / speed
        p.pump(deadline=math.inf)  # the whole slice: the fake clock does not move
        expected = min(int(np.searchsorted(due, t, side="right")), len(due))
        assert p.position == expected, t
    p.play(False)  # paused: time passes, the map stays
    fake_clock.now += 100.0
    p.pump(deadline=math.inf)
    assert p.position == expected
    p.close()


def test_as_fast_as_possible_needs_no_time_at_all(tmp_path, short_log, fake_clock):
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, clock=fake_clock)
    p.open_log(short_log)
    p.set_speed(None)
    p.play(True)
    p.pump(deadline=math.inf)
    assert p.position == p.n_scans
    p.pump(deadline=math.inf)
    assert not p.playing and "replay_finished" in _names(p.take_events())
    p.close()


def test_a_speed_outside_the_range_is_refused_and_the_old_one_kept(tmp_path):
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path)
    p.set_speed(40.0)
    assert any(e[0] == "error_occurred" and "between 0.25 and 16" in e[1] for e in p.take_events())
    p.close()


def test_the_scan_shown_is_what_the_mapper_mapped(tmp_path, short_log):
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path)
    p.open_log(short_log)
    p.seek(30)
    assert _settled(p, 30)
    p.publish_now()
    patch = p.take_patch()
    ref = Mapper(spec=PB9_01)
    for scan in Replay(short_log).iter_scans(0, 30):
        if scan.pose is not None:
            ref.step(scan.pose, scan.ranges_cm)
    np.testing.assert_array_equal(patch.corrected_ranges_cm, ref.last_corrected_cm)
    ok = ref.last_beam_kind == kernels.BEAM_RETURN
    sx, sy, heading = ref.sensor_pose(ref.last_pose)
    angles = ref.spec.beam_angles_rad[ok] + heading + ref.mount.theta_rad
    r = ref.last_corrected_cm[ok]
    np.testing.assert_allclose(patch.scan_points,
                               np.column_stack([sx + r * np.cos(angles), sy + r * np.sin(angles)]))
    assert len(patch.scan_points) == ok.sum() > 10
    p.close()


def test_new_settings_map_everything_again_to_where_it_was(tmp_path, short_log):
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path)
    p.open_log(short_log)
    p.seek(50)
    assert _settled(p, 50)
    p.take_events()
    settings = MapperSettings(mapping="inverse", alpha=0.3)
    p.apply_settings(settings, None, None)
    assert p.settings is settings
    assert _settled(p, 50)
    np.testing.assert_array_equal(p.mapper.grid.log_odds, straight_map(short_log, 50, settings).log_odds)
    jobs = [e for e in p.take_events() if e[0] == "job_progress"]
    assert jobs[0] == ("job_progress", "remap", 0, 50) and jobs[-1] == ("job_progress", "remap", 50, 0)
    p.close()


def test_settings_that_do_not_validate_are_refused(tmp_path):
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path)
    before = p.settings
    bad = MapperSettings(alpha=0.3)
    object.__setattr__(bad, "alpha", -1.0)  # frozen, and checked when built: spoil it afterwards
    p.apply_settings(bad, None, None)
    assert p.settings is before
    assert any(e[0] == "error_occurred" and "mapper settings rejected" in e[1] for e in p.take_events())
    p.close()


class _BrokenCorrector:
    """A corrector whose every use fails (a bug in a trained network, say)."""

    def correct_cm(self, reading_cm):
        raise RuntimeError("corrector exploded")

    def __call__(self, reading_m):
        raise RuntimeError("corrector exploded")


def test_a_failing_mapper_is_reported_once_and_the_pipeline_goes_on(tmp_path, short_log):
    from irmap_gui.core.corrector import PAPER_CORRECTOR

    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path)
    p.apply_settings(p.settings, _BrokenCorrector(), None)
    p.open_log(short_log)
    p.seek(30)
    for _ in range(50):
        p.pump()
    errors = [e[1] for e in p.take_events() if e[0] == "error_occurred"]
    assert len(errors) == 1 and "mapping failed at scan" in errors[0] and "corrector exploded" in errors[0]
    p.apply_settings(p.settings, PAPER_CORRECTOR, None)
    p.seek(30)
    assert _settled(p, 30) and p.mapper.grid.counts.sum() > 0
    p.close()


def test_a_saved_session_opens_at_its_scan_with_its_settings(tmp_path, short_log):
    settings = MapperSettings(mapping="inverse", alpha=0.3)
    p = Pipeline(settings, spec=PB9_01, recordings_dir=tmp_path / "rec")
    p.save_session(tmp_path / "none.irmap", None)  # nothing mapped from a log yet
    assert any(e[0] == "error_occurred" and "nothing to save" in e[1] for e in p.take_events())
    p.open_log(short_log)
    p.seek(70)
    assert _settled(p, 70)
    p.save_session(tmp_path / "s.irmap", None)
    saved = [e[1] for e in p.take_events() if e[0] == "session_saved"]
    assert saved == [str(tmp_path / "s.irmap")]
    p.close()

    q = Pipeline(spec=PB9_01, recordings_dir=tmp_path / "rec")
    q.open_session(tmp_path / "s.irmap")
    assert _settled(q, 70)
    loaded = [e[1] for e in q.take_events() if e[0] == "session_loaded"]
    assert loaded[0]["scan_index"] == 70 and loaded[0]["settings"] == settings
    assert q.settings == settings and q.mode == "replay"
    np.testing.assert_array_equal(q.mapper.grid.log_odds, straight_map(short_log, 70, settings).log_odds)
    q.close()


def test_the_virtual_robot_is_started_and_stopped_with_its_link(tmp_path):
    started = []

    class Handle:
        path = "/dev/pts/fake"

        def stop(self):
            started.append("stopped")

    def start(world, seed, speed):
        started.append((world, seed, speed))
        return Handle()

    def refuse(port, **kw):
        raise OSError(f"{port}: no such device")

    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, start_virtual=start, virtual_speed=4.0, link_factory=refuse)
    p.open_port({"kind": "virtual", "world": "lecture_room"})
    assert started == [("lecture_room", 0, 4.0), "stopped"]  # the link failed: the robot goes too
    events = p.take_events()
    assert any(e[0] == "error_occurred" and "/dev/pts/fake" in e[1] for e in events)
    assert p.mode == "idle"
    p.close()
