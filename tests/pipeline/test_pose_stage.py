"""The pose stage: a pass-through for odometry, auto resolved by the source, matching poses."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper
from irmap_gui.core.settings import MapperSettings
from irmap_gui.core.spec import PB9_01
from irmap_gui.pipeline.offline import load_scans
from irmap_gui.pipeline.pose_stage import STAGE_DESKEW, PoseStage, resolve_pose


@pytest.fixture(scope="module")
def scans(short_log):
    return load_scans(short_log, PB9_01)[0][:80]


def test_auto_resolves_by_odometry_presence():
    s = MapperSettings()
    assert s.pose == "auto"
    assert PoseStage(s, PB9_01, has_odometry=True).resolved_pose == "odometry"
    assert PoseStage(s, PB9_01, has_odometry=False).resolved_pose == "match"
    assert not PoseStage(s, PB9_01, has_odometry=True).active
    for mode in ("odometry", "match", "slam"):
        assert resolve_pose(mode, True) == mode and resolve_pose(mode, False) == mode
    with pytest.raises(ValueError, match="pose must be one of"):
        resolve_pose("gps", True)


def test_sweep_time_is_the_sensors():
    assert PB9_01.sweep_s == pytest.approx(0.16)
    from irmap_gui.pipeline.pose_stage import stage_tracker_settings

    assert stage_tracker_settings(PB9_01, deskew=True).sweep_s == PB9_01.sweep_s
    ts = PoseStage(replace(MapperSettings(), pose="match"), PB9_01, has_odometry=True).tracker_settings()
    assert ts.sweep_s == (PB9_01.sweep_s if STAGE_DESKEW else 0.0)
    assert ts.scan_period_s == PB9_01.scan_period_s


def test_odometry_is_a_bit_identical_pass_through(scans):
    s = replace(MapperSettings(), pose="odometry")
    plain, staged = Mapper(s, spec=PB9_01), Mapper(s, spec=PB9_01)
    stage = PoseStage(s, PB9_01, has_odometry=True)
    for sc in scans:
        plain.step(sc.pose, sc.ranges_cm)
        out, stats = stage.correct(sc, staged)
        assert out is sc
        staged.step(out.pose, out.ranges_cm)
    assert np.array_equal(plain.grid.log_odds, staged.grid.log_odds)
    assert stats.scans == len(scans) and stats.matched == 0
    assert "skipped" not in stats.as_dict()  # an odometry run's stats read as they always did
    assert np.array_equal(stage.corrected_trajectory, stage.odometry_trajectory)


def test_match_corrects_and_reports(scans):
    s = replace(MapperSettings(), pose="match")
    stage = PoseStage(s, PB9_01, has_odometry=True)
    m = Mapper(s, spec=PB9_01)
    for sc in scans:
        out, stats = stage.correct(sc, m)
        assert out.seq == sc.seq and np.array_equal(out.ranges_cm, sc.ranges_cm, equal_nan=True)
        m.step(out.pose, out.ranges_cm)
    assert stats.fallbacks.get("first_scan") == 1
    assert stats.matched + stats.skipped + sum(stats.fallbacks.values()) == len(scans)
    # the motion filter: some scans matched, the rest chained on the odometry
    assert stats.matched > len(scans) // 5 and stats.skipped > 0
    assert 0.5 < stats.mean_score <= 1.0
    d = stats.as_dict()
    assert d["mode"] == "match" and len(d["last_covariance"]) == 3 and d["skipped"] == stats.skipped
    # exact odometry: the matcher stays near it
    err = np.abs(stage.corrected_trajectory - stage.odometry_trajectory)
    assert err[:, :2].max() < 15.0 and err[:, 2].max() < np.radians(3)
    assert stage.optimise().shape == (len(scans), 3)  # not slam: unchanged


def test_slam_optimises_then_remaps(scans):
    from irmap_gui.pipeline.offline import map_scans

    s = replace(MapperSettings(), pose="slam")
    run = map_scans(Mapper(s, spec=PB9_01), scans)
    stage = run.stage
    assert stage.resolved_pose == "slam" and len(run.mapped) == len(scans)
    # a short straight run has no revisit; its odometry is exact, so no error of it is
    # evidenced and the graph's chain is the odometry as it is: the poses follow it
    assert stage.stats.loop_closures == 0
    assert stage.odometry_errors is not None and stage.odometry_errors.scale == 1.0
    odo = stage.odometry_trajectory
    assert np.abs(run.poses[:, :2] - odo[:, :2]).max() < 2.0
    assert np.abs(run.poses - odo).max() < np.abs(stage.tracked_trajectory - odo).max()
    assert np.array_equal(stage.corrected_trajectory, run.poses)
    # the map is the re-map at those poses
    again = Mapper(s, spec=PB9_01)
    for sc, p in zip(scans, run.poses):
        again.step(tuple(p), sc.ranges_cm, sc.t_s)
    assert np.array_equal(again.grid.log_odds, run.mapper.grid.log_odds)


def test_no_odometry_scans_get_poses(scans):
    from dataclasses import replace as rep

    bare = [rep(sc, pose=None) for sc in scans]
    s = MapperSettings()  # auto
    stage = PoseStage(s, PB9_01, has_odometry=False, start_pose=(scans[0].pose.x_cm, scans[0].pose.y_cm,
                                                         scans[0].pose.theta_rad))
    m = Mapper(s, spec=PB9_01)
    for sc in bare:
        out, stats = stage.correct(sc, m)
        assert out.pose is not None
        m.step(out.pose, out.ranges_cm)
    assert stats.mode == "match" and np.isnan(stage.odometry_trajectory).all()
    truth = np.array([(sc.pose.x_cm, sc.pose.y_cm, sc.pose.theta_rad) for sc in scans])
    assert np.abs(stage.corrected_trajectory[:, :2] - truth[:, :2]).max() < 30.0


def test_the_stage_filters_motion_and_learns_the_odometry(scans):
    from irmap_gui.pipeline.pose_stage import STAGE_MIN_TRAVEL_CM, stage_tracker_settings

    ts = stage_tracker_settings(PB9_01)
    assert ts.min_travel_cm == STAGE_MIN_TRAVEL_CM > 0 and ts.calibrate_odometry and not ts.hit_skipped
    s = replace(MapperSettings(), pose="match")
    stage = PoseStage(s, PB9_01, has_odometry=True)
    m = Mapper(s, spec=PB9_01)
    for sc in scans:
        out, _ = stage.correct(sc, m)
        m.step(out.pose, out.ranges_cm)
    cal = stage._tracker.calibration
    # exact odometry: what is learnt stays near exact, and the path near the odometry's
    assert abs(cal.scale - 1.0) < 0.05 and abs(np.degrees(cal.drift) * 100) < 3.0
    err = np.hypot(*(stage.corrected_trajectory - stage.odometry_trajectory)[:, :2].T)
    assert float(np.sqrt(np.mean(err ** 2))) < 5.0


def test_the_readings_are_corrected_once_for_tracker_and_mapper(scans):
    """The stage's tracker corrects a scan's readings for its end points and the
    mapper for the map: the second asks the same of the same readings and gets
    the first answer again, and the map is the one of correcting twice, bit for bit."""
    from irmap_gui.pipeline.offline import map_scans

    calls = {"kernel": 0}

    class Counting(Mapper):
        def classify(self, ranges_cm):
            before = self._classified_key
            out = super().classify(ranges_cm)
            if self._classified_key is not before:
                calls["kernel"] += 1
            return out

    class Twice(Mapper):
        def classify(self, ranges_cm):
            self._classified_key = None  # no memory: every call corrects anew
            return super().classify(ranges_cm)

    s = replace(MapperSettings(), pose="match")
    once, twice = Counting(s, spec=PB9_01), Twice(s, spec=PB9_01)
    run_once = map_scans(once, scans)
    run_twice = map_scans(twice, scans)
    assert np.array_equal(run_once.poses, run_twice.poses)
    assert np.array_equal(once.grid.log_odds, twice.grid.log_odds)
    assert np.array_equal(once.grid.counts, twice.grid.counts)
    # one correction per scan, though the matched ones are asked twice
    assert calls["kernel"] == len(scans)
    st = run_once.stage.stats
    assert st.scans - st.skipped > 10


def test_the_correction_memory_tells_readings_apart():
    m = Mapper(spec=PB9_01)
    r = np.full(PB9_01.n_beams, 150.0)
    a, _ = m.classify(r)
    first = a.copy()
    a[:] = -1.0  # the caller's array: the memory is not changed through it
    again, _ = m.classify(r.copy())
    np.testing.assert_array_equal(again, first)
    r2 = r.copy()
    r2[3] = 151.0
    b, _ = m.classify(r2)
    assert b[3] != first[3] and np.array_equal(np.delete(first, 3), np.delete(b, 3))
