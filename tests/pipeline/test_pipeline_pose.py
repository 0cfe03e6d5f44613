"""The live pipeline's pose stage: matching corrects a drifting replay, seeks stay exact, slam off the pump."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from irmap_gui.cli import main
from irmap_gui.core.pose.trajectory_error import ape_rmse_cm
from irmap_gui.core.settings import MapperSettings
from irmap_gui.core.spec import PB9_01
from irmap_gui.pipeline.offline import load_scans, true_poses_for
from irmap_gui.pipeline.pipeline import JOB_FULL_PATCH_S, Pipeline


@pytest.fixture(scope="module")
def drift_log(tmp_path_factory):
    """200 scans of the lecture room with odometry 2 % long and drifting 1 °/m, and the true poses."""
    path = tmp_path_factory.mktemp("pose") / "drift.irlog"
    assert main(["simulate", "--log", str(path), "--scans", "200", "--seed", "7", "--quiet",
                 "--odom-scale", "0.02", "--odom-drift", "1"]) == 0
    return path


def _run_to(p: Pipeline, k: int, limit: int = 100000) -> None:
    for _ in range(limit):
        p.pump(deadline=float("inf"))
        if p.idle and p.position == k:
            return
    raise AssertionError(f"the pipeline did not settle at {k} (at {p.position})")


def _replayed(tmp_path, log, pose, **kw) -> Pipeline:
    p = Pipeline(replace(MapperSettings(), pose=pose), recordings_dir=tmp_path, **{"spec": PB9_01, **kw})
    p.open_log(log)
    p.seek(p.n_scans)
    _run_to(p, p.n_scans)
    return p


def test_matching_corrects_a_drifting_replay(tmp_path, drift_log):
    scans = load_scans(drift_log, PB9_01)[0]
    truth = true_poses_for(drift_log, scans)
    assert truth is not None
    odo = _replayed(tmp_path / "a", drift_log, "odometry")
    match = _replayed(tmp_path / "b", drift_log, "match")
    st = match.pose_stage.stats  # the motion filter matches about every other scan
    assert match.pose_stage.resolved_pose == "match" and st.matched > 50 and st.matched + st.skipped > 150
    ape_odo = ape_rmse_cm(odo.trajectory()[:, 1:4], truth)
    ape_match = ape_rmse_cm(match.trajectory()[:, 1:4], truth)
    assert ape_match < 0.5 * ape_odo, (ape_match, ape_odo)
    # both paths are handed out: the map's (corrected) and the odometry's
    patch = match.take_patch() or (match.publish_now() or match.take_patch())
    assert patch.odometry_trajectory is not None and len(patch.odometry_trajectory) == len(scans)
    assert not np.allclose(patch.odometry_trajectory, patch.trajectory)
    np.testing.assert_allclose(match.odometry_trajectory(), odo.trajectory())
    # odometry: no second path, the stage is a pass-through
    odo.publish_now()
    assert odo.take_patch().odometry_trajectory is None
    for p in (odo, match):
        p.close()


def test_a_saved_session_keeps_both_trajectories(tmp_path, drift_log):
    from irmap_gui.store.session import load_session

    p = _replayed(tmp_path, drift_log, "match")
    out = tmp_path / "run.irmap"
    p.save_session(out)
    assert any(e[0] == "session_saved" for e in p.take_events())
    s = load_session(out)
    np.testing.assert_allclose(s.trajectory, p.odometry_trajectory())
    np.testing.assert_allclose(s.corrected_trajectory, p.trajectory())
    p.close()


def test_auto_keeps_odometry_where_the_log_has_it(tmp_path, drift_log):
    p = _replayed(tmp_path, drift_log, "auto")
    assert p.pose_stage.resolved_pose == "odometry"
    p.close()


def test_seeks_with_matching_on_give_the_straight_runs_map(tmp_path, drift_log):
    straight = _replayed(tmp_path / "s", drift_log, "match", checkpoint_interval=40)
    ref = {}
    p = Pipeline(replace(MapperSettings(), pose="match"), spec=PB9_01, recordings_dir=tmp_path / "p",
                 checkpoint_interval=40)
    p.open_log(drift_log)
    for k in (130, 70, 0, 150, 95):
        p.seek(k)
        _run_to(p, k)
        if k not in ref:
            q = Pipeline(replace(MapperSettings(), pose="match"), spec=PB9_01, recordings_dir=tmp_path / f"q{k}")
            q.open_log(drift_log)
            q.seek(k)
            _run_to(q, k)
            ref[k] = q.mapper.grid.log_odds.copy()
            q.close()
        np.testing.assert_array_equal(p.mapper.grid.log_odds, ref[k])
    p.seek(p.n_scans)
    _run_to(p, p.n_scans)
    np.testing.assert_array_equal(p.mapper.grid.log_odds, straight.mapper.grid.log_odds)
    np.testing.assert_array_equal(p.trajectory(), straight.trajectory())
    for x in (p, straight):
        x.close()


def test_new_pose_setting_maps_again(tmp_path, drift_log):
    p = _replayed(tmp_path, drift_log, "odometry")
    before = p.mapper.grid.log_odds.copy()
    p.apply_settings(replace(p.settings, pose="match"))
    _run_to(p, p.n_scans)
    assert p.pose_stage.resolved_pose == "match"
    assert not np.array_equal(before, p.mapper.grid.log_odds)
    p.close()


def test_slam_optimises_off_the_pump_and_remaps(tmp_path, drift_log, monkeypatch):
    import irmap_gui.pipeline.loop_job as lj

    release = threading.Event()
    entered = threading.Event()

    def slow_close_loops(poses, points, cell_cm, odometry=None):
        entered.set()
        assert release.wait(30), "the test never released the optimisation"
        out = np.asarray(poses, dtype=float).copy()
        out[:, 0] += 10.0  # a visible correction: the map must be made again from it
        return out, []

    monkeypatch.setattr(lj, "run_close_loops", slow_close_loops)
    p = _replayed(tmp_path, drift_log, "slam")
    assert entered.wait(30) and p.optimising
    before = p.trajectory().copy()
    t0 = time.perf_counter()
    for _ in range(20):
        p.pump()
    assert time.perf_counter() - t0 < 1.0  # the pump does not wait for the optimisation
    assert p.optimising
    release.set()
    p._opt_thread.join(30)
    _run_to(p, p.n_scans)
    messages = [e for e in p.take_events() if e[0] == "message_logged"]
    assert any("re-mapping with the optimised poses" in e[2] for e in messages)
    np.testing.assert_allclose(p.trajectory()[:, 1], before[:, 1] + 10.0)
    assert not p.optimising
    # once: the map is at the end again, but the run has been optimised already
    for _ in range(5):
        p.pump()
    assert not p.optimising
    p.close()


def test_slam_with_the_real_optimiser_says_what_it_found(tmp_path, drift_log):
    p = _replayed(tmp_path, drift_log, "slam")
    events = []
    for _ in range(100000):
        p.pump(deadline=float("inf"))
        events += p.take_events()
        if not p.optimising and p.idle and any(
                e[0] == "message_logged" and "re-mapping" in e[2] for e in events):
            break
        if p.optimising:
            p._opt_thread.join(120)  # the test's thread may wait; the pump never does
    else:
        raise AssertionError("no loop-closure message")
    assert p.position == p.n_scans
    p.close()


def test_the_virtual_robot_gets_the_odometry_errors_asked_for(tmp_path):
    started = []

    class Handle:
        path = "/dev/pts/fake"

        def stop(self):
            pass

    def start(world, seed, speed):
        started.append(world)
        return Handle()

    def refuse(port, **kw):
        raise OSError(f"{port}: no such device")

    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, start_virtual=start, link_factory=refuse)
    p.open_port({"kind": "virtual", "world": "loop_ring", "odom_scale": 0.02, "odom_drift": 1.0})
    p.open_port({"kind": "virtual", "world": "lecture_room"})
    world, plain = started
    assert world.robot["odometry_scale"] == 0.02 and world.robot["odometry_drift_deg_per_m"] == 1.0
    assert plain == "lecture_room"  # exact odometry: the bundled world as it is
    p.close()


def test_the_remap_after_a_loop_closure_is_spread_over_pumps_and_gives_the_same_map(tmp_path, drift_log,
                                                                                  monkeypatch):
    import irmap_gui.pipeline.loop_job as lj

    def shifted(poses, points, cell_cm, odometry=None):
        out = np.asarray(poses, dtype=float).copy()
        out[:, 1] -= 7.0
        return out, []

    monkeypatch.setattr(lj, "run_close_loops", shifted)

    class Clock:  # every look at the clock costs a millisecond: pumps end by the work they did
        t = 0.0

        def __call__(self):
            self.t += 0.001
            return self.t

    def remapped(slice_s, name):
        clock = Clock()
        p = Pipeline(replace(MapperSettings(), pose="slam"), spec=PB9_01, recordings_dir=tmp_path / name,
                     clock=clock, slice_s=slice_s)
        p.open_log(drift_log)
        p.seek(p.n_scans)
        _run_to(p, p.n_scans)
        assert p.optimising
        p._opt_thread.join(30)
        pumps, mapped, whole_maps = 0, [], 0
        t_start = clock.t
        while True:
            steps = p._steps
            p.pump()
            pumps += 1
            mapped.append(p._steps - steps)
            patch = p.take_patch()
            whole_maps += patch is not None and patch.grid_changed
            if not p.optimising and p.idle and p.position == p.n_scans:
                break
            assert pumps < 10_000
        assert any("re-mapping with the optimised poses" in e[2] for e in p.take_events()
                   if e[0] == "message_logged")
        # whole-map patches (each a whole redraw in the GUI) at most every JOB_FULL_PATCH_S
        assert whole_maps <= (clock.t - t_start) / JOB_FULL_PATCH_S + 2, (whole_maps, clock.t - t_start)
        grid = p.mapper.grid.log_odds.copy(), p.trajectory().copy()
        p.close()
        return pumps, max(mapped), grid

    pumps, most, (grid, traj) = remapped(0.016, "chunked")
    assert pumps > 10 and most < 30  # 200 scans, a few each pump: never the whole log at once
    one_pump, most_one, (grid_one, traj_one) = remapped(1e9, "whole")
    assert one_pump <= 3 and most_one == 200  # the same re-map with no deadline: one pump
    np.testing.assert_array_equal(grid, grid_one)
    np.testing.assert_array_equal(traj, traj_one)
