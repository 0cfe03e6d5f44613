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


def test_it_learns_speed_and_turn_rate_and_then_predicts_the_arc():
    truth = _unicycle(80, 3.0, 2.0)
    f = VelocityFilter()
    f.start(truth[0])
    R = np.diag([1.0, 1.0, math.radians(0.5) ** 2])
    for p in truth[1:60]:
        f.predict()
        f.update(p, R)
    assert f.x[3] == pytest.approx(3.0, abs=0.05)
    assert math.degrees(f.x[4]) == pytest.approx(2.0, abs=0.05)
    # 20 scans on without a measurement: the chord-at-mid-heading model follows the arc
    for p in truth[60:]:
        pred = f.predict()
    assert math.hypot(*(pred[:2] - truth[-1][:2])) < 0.5
    assert abs(math.degrees(se2.wrap(pred[2] - truth[-1][2]))) < 0.2


def test_along_a_corridor_the_speed_is_kept_and_across_it_the_match_corrects():
    truth = _unicycle(70, 3.0, 0.0)
    f = VelocityFilter()
    f.start(truth[0])
    good = np.diag([1.0, 1.0, math.radians(0.5) ** 2])
    for p in truth[1:40]:
        f.predict()
        f.update(p, good)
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
