"""Online tracking: a drifting odometry corrected by matching each scan against the map."""

import math

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper
from irmap_gui.core.pose import se2, tracker
from irmap_gui.core.spec import PB9_01

from . import _sim

N_SCANS = 250  # about 5 m of the lecture room's path, turns included


def _errors(P, T):
    e = np.hypot(P[:, 0] - T[:, 0], P[:, 1] - T[:, 1])
    th = np.degrees(np.abs(se2.wrap(P[:, 2] - T[:, 2])))
    return float(np.sqrt(np.mean(e ** 2))), float(e.max()), float(th.mean())


@pytest.fixture(scope="module")
def run():
    poses, ranges, _ = _sim.run("lecture_room", N_SCANS)
    return poses, ranges


def test_tracking_corrects_a_drifting_odometry(run):
    truth, ranges = run
    odo = _sim.drifting_odometry(truth, 0.02, 1.0)  # 2 % long, 1 deg/m
    mapper = Mapper(spec=PB9_01)
    corrected, steps, tr = tracker.track_run(odo, ranges, mapper)
    o_rmse, o_max, o_th = _errors(odo, truth)
    c_rmse, c_max, c_th = _errors(corrected, truth)
    assert o_rmse > 15.0
    assert c_rmse < 0.4 * o_rmse
    assert c_max < 0.5 * o_max
    assert c_th < o_th
    # the stats say what happened to every scan
    st = tr.stats
    assert st["scans"] == len(truth)
    assert st["matched"] + sum(st["fallbacks"].values()) == len(truth)
    assert st["fallbacks"]["first_scan"] == 1
    assert steps[0].match is None and steps[0].fallback == "first_scan"
    for s in steps[1:]:
        assert s.match is not None and s.match.covariance.shape == (3, 3)
        if s.fallback:
            assert s.match.reason
    # the mapper holds the map made from the corrected poses
    assert mapper.last_pose.x_cm == pytest.approx(corrected[-1, 0])


def test_without_odometry_the_last_motion_is_the_prediction(run):
    truth, ranges = run
    n = 40
    odo = np.full((n, 3), np.nan)
    odo[0] = truth[0]
    corrected, steps, _ = tracker.track_run(odo, ranges[:n], Mapper(spec=PB9_01))
    assert np.all(np.isfinite(corrected))
    assert _errors(corrected, truth[:n])[1] < 15.0


def test_deskew_in_the_tracker_and_settings_checked(run):
    truth, ranges = run
    tr = tracker.PoseTracker(Mapper(spec=PB9_01), tracker.TrackerSettings(sweep_s=0.16))
    inc = np.array([3.0, 0.0, math.radians(10.0)])
    still = tr.points(ranges[10])
    bent = tr.points(ranges[10], inc, 0.16)
    assert still.shape == bent.shape and not np.allclose(still, bent)
    with pytest.raises(ValueError, match="sweep_direction"):
        tracker.TrackerSettings(sweep_direction=0).validate()
    with pytest.raises(ValueError, match="map_source"):
        tracker.TrackerSettings(map_source="x").validate()


def test_the_motion_filter_passes_exact_odometry_through(run):
    truth, ranges = run
    n = 120
    s = tracker.TrackerSettings(min_travel_cm=1e6, min_turn_deg=1e6)
    corrected, steps, tr = tracker.track_run(truth[:n], ranges[:n], Mapper(spec=PB9_01), s)
    # never far enough to match: every pose is the odometry's, chained increment by increment
    assert np.allclose(corrected[:, :2], truth[:n, :2], atol=1e-6)
    assert np.allclose(se2.wrap(corrected[:, 2] - truth[:n, 2]), 0.0, atol=1e-9)
    assert tr.stats["skipped"] == n - 1 and tr.stats["matched"] == 0
    assert all(st.skipped and st.match is None and st.fallback == "" for st in steps[1:])
    # a few centimetres: some scans are matched, most are not, and the path stays close
    s = tracker.TrackerSettings(min_travel_cm=15.0, min_turn_deg=5.0)
    corrected, steps, tr = tracker.track_run(truth[:n], ranges[:n], Mapper(spec=PB9_01), s)
    st = tr.stats
    assert 0 < st["matched"] + sum(st["fallbacks"].values()) - 1 < st["skipped"]
    assert st["scans"] == st["matched"] + st["skipped"] + sum(st["fallbacks"].values())
    assert _errors(corrected, truth[:n])[0] < 5.0
    with pytest.raises(ValueError, match="min_travel_cm"):
        tracker.TrackerSettings(min_travel_cm=-1.0).validate()


def test_odometry_calibration_learns_a_scale_and_a_drift():
    rng = np.random.default_rng(0)
    cal = tracker.OdometryCalibration(length_cm=400.0, prior_cm=50.0)
    assert np.allclose(cal.apply([3.0, 0.0, 0.1]), [3.0, 0.0, 0.1])  # exact until shown otherwise
    drift = math.radians(2.0) / 100.0  # the odometry turns 2 deg/m too little
    err = np.zeros(3)
    for k in range(600):
        true = np.array([2.5, 0.0, 0.0 if k % 50 else 0.3])
        odo = np.array([true[0] * 1.05, 0.0, true[2] * 1.05 - drift * true[0]])  # 5 % long
        # the corrected poses' errors (0.5 cm, 0.5 deg) do not add up: increments telescope
        new = rng.normal(0.0, [0.5, 0.5, math.radians(0.5)])
        cal.add(odo, true + new - err)
        err = new
    assert cal.scale == pytest.approx(1 / 1.05, abs=0.01)
    assert 1.0 < math.degrees(cal.drift) * 100 < 2.2  # shrunk a little towards exact odometry by the prior
    back = cal.apply([2.5 * 1.05, 0.0, -drift * 2.5])
    assert back[0] == pytest.approx(2.5, abs=0.03) and abs(back[2]) < 0.5 * drift * 2.5
    with pytest.raises(ValueError, match="calibration_length_cm"):
        tracker.TrackerSettings(calibration_length_cm=0.0).validate()


def test_the_adaptive_fusion_learns_the_drift_it_corrects(run):
    from irmap_gui.core.pose.fusion import AdaptiveSettings

    truth, ranges = run
    odo = _sim.drifting_odometry(truth, 0.02, 1.0)  # 2 % long, 1 deg/m counter-clockwise
    corrected, _, tr = tracker.track_run(odo, ranges, Mapper(spec=PB9_01),
                                          tracker.TrackerSettings(adaptive=AdaptiveSettings()))
    o_rmse, _, _ = _errors(odo, truth)
    c_rmse, _, _ = _errors(corrected, truth)
    assert c_rmse < 0.4 * o_rmse
    # the learnt errors are the odometry's, taken out: distances read long, heading turned clockwise back
    assert tr.fusion.scale < 1.0
    assert -1.5 < tr.fusion.drift_deg_per_m < -0.5


def test_the_point_to_line_refinement_tracks_and_says_so(run):
    truth, ranges = run
    odo = _sim.drifting_odometry(truth, 0.02, 1.0)
    s = tracker.TrackerSettings(surface=True)
    corrected, steps, tr = tracker.track_run(odo, ranges, Mapper(spec=PB9_01), s)
    o_rmse, _, _ = _errors(odo, truth)
    c_rmse, _, _ = _errors(corrected, truth)
    assert c_rmse < 0.5 * o_rmse
    assert tr.surfaces is not None and tr.surfaces.n_scans == len(truth)
    refined = [st for st in steps[1:] if st.match is not None and st.match.accepted]
    assert len(refined) > 0.8 * (len(truth) - 1)
    assert tr.stats["matched"] >= len(refined) - sum(1 for st in refined if st.match.verdict != "ok")
    # off by default: no surface map kept
    assert tracker.PoseTracker(Mapper(spec=PB9_01)).surfaces is None
    with pytest.raises(ValueError, match="surface_min_used"):
        tracker.TrackerSettings(surface=True, surface_min_used=1).validate()
