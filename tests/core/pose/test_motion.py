"""The constant-velocity filter for tracking without odometry: a unicycle, corrected only where a match constrains."""

import math

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper
from irmap_gui.core.pose import se2, tracker
from irmap_gui.core.pose.motion import MAX_GAP_SCANS, VelocityFilter, VelocitySettings
from irmap_gui.core.spec import PB9_01

from . import _sim


def _unicycle(n, v, w_deg, start=(0.0, 0.0, 0.0)):
    """True poses of a unicycle at constant speed v (cm/scan) and turn rate (deg/scan), exact arcs."""
    out = [np.array(start, dtype=float)]
    w = math.radians(w_deg)
    for _ in range(n - 1):
        x, y, t = out[-1]
        if abs(w) < 1e-12:
            out.append(np.array([x + v * math.cos(t), y + v * math.sin(t), t]))
        else:
            r = v / w
            out.append(np.array([x + r * (math.sin(t + w) - math.sin(t)), y - r * (math.cos(t + w) - math.cos(t)),
                                 t + w]))
    return np.array(out)


def _learnt(truth, n, R):
    """A filter started at the first true pose and corrected by the next ``n - 1`` exactly."""
    f = VelocityFilter()
    f.start(truth[0])
    for p in truth[1:n]:
        f.predict()
        f.update(p, R)
    return f


def test_it_learns_speed_and_turn_rate_and_then_predicts_the_arc():
    truth = _unicycle(80, 3.0, 2.0)
    f = _learnt(truth, 60, np.diag([1.0, 1.0, math.radians(0.5) ** 2]))
    assert f.x[3] == pytest.approx(3.0, abs=0.05)
    assert math.degrees(f.x[4]) == pytest.approx(2.0, abs=0.05)
    # 20 scans on without a measurement: the chord-at-mid-heading model follows the arc
    for p in truth[60:]:
        pred = f.predict()
    assert math.hypot(*(pred[:2] - truth[-1][:2])) < 0.5
    assert abs(math.degrees(se2.wrap(pred[2] - truth[-1][2]))) < 0.2


def test_along_a_corridor_the_speed_is_kept_and_across_it_the_match_corrects():
    truth = _unicycle(70, 3.0, 0.0)
    f = _learnt(truth, 40, np.diag([1.0, 1.0, math.radians(0.5) ** 2]))
    # a corridor along x: the match is drawn 2 cm back each scan (what the mapped side does) and is
    # known only across (y), and it says the robot is 4 cm to the left
    corridor = np.diag([1e6, 1.0, math.radians(0.5) ** 2])
    for p in truth[40:]:
        f.predict()
        pose = f.update(p + np.array([-2.0, 4.0, 0.0]), corridor)
    assert abs(pose[0] - truth[-1][0]) < 1.0  # the speed from before carried it
    assert pose[1] - truth[-1][1] == pytest.approx(4.0, abs=0.5)  # across, the match decides
    assert f.x[3] == pytest.approx(3.0, abs=0.1)


def test_a_gap_of_two_periods_moves_twice_as_far_and_a_pause_is_capped():
    f = VelocityFilter()
    f.start((0.0, 0.0, 0.0))
    f.x[3] = 3.0
    x0 = f.x.copy()
    p2 = f.predict(2.0)
    assert p2[0] == pytest.approx(6.0)
    f.x = x0.copy()
    p_long = f.predict(1000.0)
    assert p_long[0] == pytest.approx(3.0 * MAX_GAP_SCANS)
    with pytest.raises(ValueError, match="accel_cm"):
        VelocitySettings(accel_cm=0.0).validate()


def test_without_odometry_the_filter_tracks_better_than_repeating_the_last_motion():
    truth, ranges, _ = _sim.run("lecture_room", 160)
    odo = np.full_like(truth, np.nan)
    err = {}
    for name, vf in (("repeat", None), ("filter", VelocitySettings())):
        s = tracker.TrackerSettings(matcher=tracker.MatcherSettings(prior_weight=0.5), velocity_filter=vf)
        est, _, _ = tracker.track_run(odo, ranges, Mapper(spec=PB9_01), s, start_pose=truth[0])
        err[name] = float(np.sqrt(np.mean(np.sum((est[:, :2] - truth[:, :2]) ** 2, axis=1))))
    assert err["filter"] < 0.7 * err["repeat"], err


def test_the_smoothed_pose_a_few_scans_back_is_closer_to_the_truth_than_the_filtered_one():
    truth = _unicycle(120, 3.0, 1.5)
    rng = np.random.default_rng(4)
    R = np.diag([4.0, 4.0, math.radians(1.0) ** 2])
    lag = 8
    f = VelocityFilter(history=lag)
    f.start(truth[0])
    filtered, smoothed = [], {}
    for k, p in enumerate(truth[1:], start=1):
        f.predict()
        z = p + rng.normal(0.0, 1.0, 3) * np.sqrt(np.diag(R))
        filtered.append(f.update(z, R))
        if k > lag:
            smoothed[k - lag] = f.smoothed_pose(lag)
    assert np.allclose(f.smoothed_pose(0), f.x[:3])
    keys = [k for k in smoothed if k > 30]  # the filter has learnt the motion by then
    err_f = np.mean([math.hypot(*(filtered[k - 1][:2] - truth[k][:2])) for k in keys])
    err_s = np.mean([math.hypot(*(smoothed[k][:2] - truth[k][:2])) for k in keys])
    th_f = np.mean([abs(se2.wrap(filtered[k - 1][2] - truth[k][2])) for k in keys])
    th_s = np.mean([abs(se2.wrap(smoothed[k][2] - truth[k][2])) for k in keys])
    assert err_s < 0.8 * err_f, (err_s, err_f)
    assert th_s < 0.8 * th_f, (th_s, th_f)
    # asked further back than kept: the oldest kept scan
    assert np.all(np.isfinite(f.smoothed_pose(50)))
    with pytest.raises(ValueError, match="history"):
        VelocityFilter(history=-1)


def _weak(**kw):
    s = tracker.TrackerSettings(velocity_filter=VelocitySettings(), **kw)
    return tracker.PoseTracker(Mapper(spec=PB9_01), s)._weak_direction_noise


def test_a_weak_direction_beyond_its_threshold_is_widened_and_the_others_are_not():
    R = np.diag([16.0, 1.0, 1e-4])  # 4 cm along x, 1 cm along y
    W = _weak(no_odometry_weak_std_cm=2.5, no_odometry_weak_power=4.0)(R)
    assert W[0, 0] == pytest.approx(16.0 * (4.0 / 2.5) ** 4)
    assert W[1, 1] == pytest.approx(1.0) and W[2, 2] == pytest.approx(1e-4)
    assert np.allclose(_weak(no_odometry_weak_std_cm=5.0)(R), R)  # within it: as it is
    assert np.allclose(_weak()(R), R)  # off by default
    with pytest.raises(ValueError, match="no_odometry_hit_lag"):
        tracker.TrackerSettings(no_odometry_hit_lag=-1).validate()
    with pytest.raises(ValueError, match="no_odometry_weak_std_cm"):
        tracker.TrackerSettings(no_odometry_weak_std_cm=math.nan).validate()


def test_matches_drawn_back_along_their_weak_direction_slow_the_filter_less_when_it_is_widened():
    truth = _unicycle(90, 3.0, 0.0)
    good = np.diag([1.0, 1.0, math.radians(0.5) ** 2])
    # a face at the edge of the view: 4 cm along x, and each match drawn 1 cm behind the prediction
    # (towards the part of the map seen before, which the estimate has made)
    weak = np.diag([16.0, 1.0, math.radians(0.5) ** 2])
    lag = {}
    for name, widen in (("as_is", _weak()), ("widened", _weak(no_odometry_weak_std_cm=2.5))):
        f = _learnt(truth, 30, good)
        for p in truth[30:]:
            pred = f.predict()
            pose = f.update(np.array([pred[0] - 1.0, p[1], p[2]]), widen(weak))
        lag[name] = truth[-1][0] - pose[0]
    assert lag["as_is"] > 5.0, lag
    assert lag["widened"] < 0.5 * lag["as_is"], lag


def test_without_odometry_a_scan_enters_the_hit_map_only_after_the_lag():
    truth, ranges, _ = _sim.run("lecture_room", 8)
    s = tracker.TrackerSettings(matcher=tracker.MatcherSettings(prior_weight=0.5), velocity_filter=VelocitySettings(),
                                no_odometry_hit_lag=3)
    tr = tracker.PoseTracker(Mapper(spec=PB9_01), s, start_pose=truth[0])
    for r in ranges[:6]:
        tr.step(None, r)
    assert tr.hits.n_scans == 1 + (5 - 3)  # the first scan at once, then each three scans late
    # with odometry nothing waits
    tr2 = tracker.PoseTracker(Mapper(spec=PB9_01), s)
    for p, r in zip(truth[:6], ranges[:6]):
        tr2.step(p, r)
    assert tr2.hits.n_scans == 6


def test_without_odometry_the_stage_settings_track_the_lecture_room_closer_than_before():
    from dataclasses import replace

    from irmap_gui.pipeline.pose_stage import stage_tracker_settings

    truth, ranges, _ = _sim.run("lecture_room", 250)
    odo = np.full_like(truth, np.nan)
    stage = stage_tracker_settings(PB9_01)
    err = {}
    for name, s in (("stage", stage), ("before", replace(stage, no_odometry_weak_std_cm=0.0, no_odometry_hit_lag=0))):
        est, _, _ = tracker.track_run(odo, ranges, Mapper(spec=PB9_01), s, start_pose=truth[0])
        err[name] = float(np.sqrt(np.mean(np.sum((est[:, :2] - truth[:, :2]) ** 2, axis=1))))
    assert err["stage"] < 0.6 * err["before"], err
