"""The odometry's errors fitted over the whole run, and the graph that uses them without a closure."""

import math

import numpy as np
import pytest

from irmap_gui.core.pose import loop_closure, se2

from .test_loop_closure_chain import SCALE, _ape, _closures, _loop, _odometry, _tracked


def _biased(truth, seed=3, wander_deg=3.0, wander_cm=5.0):
    """A tracker anchored to its map: its pose off the truth by a few centimetres and
    degrees that come and go over tens of scans (the lecture room's heading: up to 6 deg
    in the far part), not growing. Stretch by stretch that looks like an odometry error;
    over the whole run it averages out."""
    rng = np.random.default_rng(seed)
    n = len(truth)
    t = np.linspace(0, 1, n)
    ph = rng.uniform(0, 2 * math.pi, 3)
    out = truth.copy()
    out[:, 0] += wander_cm * np.sin(2 * math.pi * 4 * t + ph[0])
    out[:, 1] += wander_cm * np.sin(2 * math.pi * 5 * t + ph[1])
    out[:, 2] += math.radians(wander_deg) * np.sin(2 * math.pi * 6 * t + ph[2])
    out[0] = truth[0]
    return out


def test_the_whole_run_fit_recovers_the_errors_where_stretches_are_misled():
    truth = _loop()
    odo = _odometry(truth)
    for seed in (3, 4, 5):
        tracked = _biased(truth, seed)
        fit = loop_closure.fit_odometry_errors_whole_run(odo, tracked)
        assert fit.windows == len(truth) and fit.t > 5.0
        assert fit.scale == pytest.approx(1 / (1 + SCALE), abs=4e-3)
        whole = _ape(fit.dead_reckon(odo, truth[0]), truth)
        windows = loop_closure.fit_odometry_errors(odo, tracked)
        stretch = _ape(windows.dead_reckon(odo, truth[0]), truth)
        assert whole < 5.0 and whole < 0.5 * stretch, (seed, whole, stretch)
    # the dead reckoning is the chain of the corrected increments
    P = [truth[0]]
    for d in fit.increments(odo):
        P.append(se2.compose(P[-1], d))
    assert np.allclose(np.array(P), fit.dead_reckon(odo, truth[0]))


def test_closures_enter_the_whole_run_fit():
    truth = _loop()
    odo = _odometry(truth)
    tracked = _biased(truth, 3)
    closures = _closures(truth, int(300 / 4))
    without = loop_closure.fit_odometry_errors_whole_run(odo, tracked)
    with_loops = loop_closure.fit_odometry_errors_whole_run(odo, tracked, closures)
    assert with_loops != without
    # closures that disagree with the tracked poses move the fit
    wrong = [loop_closure.Edge(e.i, e.j, e.measurement + np.array([30.0, 0.0, 0.0]), e.covariance, "loop")
             for e in closures]
    assert loop_closure.fit_odometry_errors_whole_run(odo, tracked, wrong).scale != with_loops.scale


def test_an_error_not_evidenced_is_not_taken_out():
    # exact odometry, a tracker with its own errors: fitting would take those for the odometry's
    truth = _loop()
    fit = loop_closure.fit_odometry_errors_whole_run(truth, _biased(truth, 6))
    assert fit.windows == len(truth) and fit.t < 5.0
    assert (fit.scale, fit.turn, fit.drift_rad_per_cm) == (1.0, 0.0, 0.0)
    # a small error is evidenced all the same (0.5 %, 0.25 deg/m: raw, the lecture room maps at 0.74)
    small = loop_closure.fit_odometry_errors_whole_run(_odometry(truth, 0.005, 0.25), _biased(truth, 6))
    assert small.t >= 5.0 and small.scale == pytest.approx(1 / 1.005, abs=4e-3)
    # scans without odometry, or too few: no fit at all
    assert loop_closure.fit_odometry_errors_whole_run(np.full((50, 3), np.nan), truth[:50]).windows == 0
    assert loop_closure.fit_odometry_errors_whole_run(truth[:5], truth[:5]).windows == 0
    with pytest.raises(ValueError, match="3 odometry poses for 4"):
        loop_closure.fit_odometry_errors_whole_run(np.zeros((3, 3)), np.zeros((4, 3)))


def test_without_closures_the_calibrated_chain_still_mends_the_tracked_poses():
    pytest.importorskip("gtsam")
    truth = _loop()
    odo = _odometry(truth)
    tracked = _biased(truth, 4)
    opt, closures = loop_closure.close_loops(tracked, [np.zeros((0, 2))] * len(truth), odometry=odo)
    assert closures == []
    assert _ape(opt, truth) < 0.5 * _ape(tracked, truth)
    # without odometry nothing is there to mend them with: unchanged
    opt2, _ = loop_closure.close_loops(tracked, [np.zeros((0, 2))] * len(truth))
    assert np.array_equal(opt2, tracked)
    # and with the stretch fit asked for, as before: its graph, not the whole run's
    g, errors = loop_closure.build_graph(tracked, [], loop_closure.LoopClosureSettings(calibration="windows"),
                                         odometry=odo)
    assert errors.t != errors.t  # NaN: the stretch fit has no t


def test_auto_calibration_takes_the_fit_whose_dead_reckoning_meets_the_closures():
    pytest.importorskip("gtsam")
    truth = _loop()
    odo = _odometry(truth)
    closures = _closures(truth, int(300 / 4))
    for tracked, expected in ((_biased(truth, 4), "whole_run"), (_tracked(truth, 3), None)):
        _, errors = loop_closure.build_graph(tracked, closures, odometry=odo)
        fits = {"windows": loop_closure.fit_odometry_errors(odo, tracked),
                "whole_run": loop_closure.fit_odometry_errors_whole_run(odo, tracked, closures)}
        res = {k: loop_closure.loop_residual(closures, f.dead_reckon(odo, tracked[0])) for k, f in fits.items()}
        best = min(res, key=res.get)
        assert errors == fits[best]
        if expected:  # a tracker anchored to its map: the stretches are misled, the closures say so
            assert best == expected and res["windows"] > 2 * res["whole_run"]
    # without closures: the whole run's fit
    _, e0 = loop_closure.build_graph(tracked, [], odometry=odo)
    assert e0 == loop_closure.fit_odometry_errors_whole_run(odo, tracked)
    # turning all the time: no stretch to fit, so even with closures the whole run's
    th = np.radians(np.arange(200) * 2.0)
    circle = np.column_stack([100 * np.cos(th), 100 * np.sin(th), th + math.pi / 2])
    near = [loop_closure.Edge(0, 180, se2.between(circle[0], circle[180]), np.eye(3), "loop")]
    _, e1 = loop_closure.build_graph(circle, near, odometry=_odometry(circle))
    assert e1.windows == len(circle) and math.isfinite(e1.t)


def test_loop_residual_is_zero_at_the_measured_poses_and_grows_off_them():
    truth = _loop()[:100]
    cov = np.diag([4.0, 4.0, math.radians(1.0) ** 2])
    closures = [loop_closure.Edge(0, 90, se2.between(truth[0], truth[90]), cov, "loop")]
    assert loop_closure.loop_residual(closures, truth) == pytest.approx(0.0, abs=1e-9)
    off = truth.copy()
    off[90, 0] += 2.0
    off[1, 0] += 50.0  # a pose no closure touches does not count
    assert loop_closure.loop_residual(closures, off) == pytest.approx(1.0, rel=1e-6)
    assert loop_closure.loop_residual([], off) == 0.0


def test_calibration_settings_are_checked():
    with pytest.raises(ValueError, match="calibration must be one of auto, whole_run, windows"):
        loop_closure.LoopClosureSettings(calibration="magic").validate()
    with pytest.raises(ValueError, match="calibration_min_t"):
        loop_closure.LoopClosureSettings(calibration_min_t=0).validate()
    with pytest.raises(ValueError, match="calibration_std_deg"):
        loop_closure.LoopClosureSettings(calibration_std_deg=-1).validate()
