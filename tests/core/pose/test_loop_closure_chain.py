"""The pose graph's chain: the odometry with its fitted errors out, against the tracked increments."""

import math

import numpy as np
import pytest

from irmap_gui.core.pose import loop_closure, se2
from irmap_gui.core.pose.posegraph import Edge, PoseGraph

SCALE, DRIFT_DEG_PER_M = 0.02, 1.0  # the simulator's bench_pose drift: 2 % long, 1 deg/m
#: The stretch-by-stretch fit these tests are about (``auto`` may take the whole run's).
STRETCHES = loop_closure.LoopClosureSettings(calibration="windows")


def _loop(step_cm=4.0, w_cm=800.0, h_cm=400.0, overlap_cm=300.0):
    """True poses round a rectangle, clockwise, turning in 5-deg steps while driving slowly; on past the start."""
    poses, x, y, th = [], 0.0, 0.0, 0.0
    for side in (w_cm, h_cm, w_cm, h_cm, overlap_cm):
        for _ in range(int(side / step_cm)):
            poses.append((x, y, th))
            x, y = x + step_cm * math.cos(th), y + step_cm * math.sin(th)
        if side != overlap_cm:
            for _ in range(18):
                poses.append((x, y, th))
                x, y = x + 0.5 * math.cos(th), y + 0.5 * math.sin(th)
                th -= math.radians(5.0)
    return np.array(poses)


def _odometry(truth, scale=SCALE, drift_deg_per_m=DRIFT_DEG_PER_M, noise=0.0, seed=1):
    """Dead reckoning with the simulator's errors: the scale stretches both wheels (turns too), the drift per metre."""
    rng = np.random.default_rng(seed)
    out = [truth[0].copy()]
    for a, b in zip(truth[:-1], truth[1:]):
        d = se2.between(a, b)
        ds = math.hypot(d[0], d[1])
        out.append(se2.compose(out[-1], [d[0] * (1 + scale), d[1] * (1 + scale),
                                         d[2] * (1 + scale) + math.radians(drift_deg_per_m) * ds / 100.0
                                         + noise * rng.standard_normal()]))
    return np.array(out)


def _tracked(truth, seed=2):
    """What a scan-to-map tracker gives: its heading wandering by a degree or so and back
    (a slow random walk pulled back to zero, which turns the path from there on), and
    jittering by 0.3 deg from scan to scan."""
    rng = np.random.default_rng(seed)
    out, e = [truth[0].copy()], 0.0
    for a, b in zip(truth[:-1], truth[1:]):
        d = se2.between(a, b)
        e_new = 0.99 * e + math.radians(0.15) * rng.standard_normal()
        out.append(se2.compose(out[-1], [d[0], d[1], d[2] + e_new - e]))
        e = e_new
    P = np.array(out)
    P[:, 2] += math.radians(0.3) * rng.standard_normal(len(P))
    return P


def _closures(truth, n_overlap):
    """True relative poses between the overshoot and the start, as the submap matches measure them."""
    n = len(truth)
    cov = np.diag([3.0 ** 2, 3.0 ** 2, math.radians(0.8) ** 2])
    out = []
    for j in range(n - n_overlap + 5, n, 10):
        i = int(np.argmin(np.hypot(truth[:200, 0] - truth[j, 0], truth[:200, 1] - truth[j, 1])))
        out.append(Edge(i, j, se2.between(truth[i], truth[j]), cov, "loop", 0.9))
    return out


def _ape(P, T):
    return float(np.sqrt(np.mean(np.sum((P[:, :2] - T[:, :2]) ** 2, axis=1))))


def test_the_odometry_errors_are_fitted_against_the_tracked_poses():
    truth = _loop()
    odo = _odometry(truth)
    fit = loop_closure.fit_odometry_errors(odo, truth)
    assert fit.windows > 30
    assert fit.scale == pytest.approx(1 / (1 + SCALE), abs=1e-3)
    assert fit.turn == pytest.approx(1 / (1 + SCALE) - 1, abs=2e-3)
    # drift per odometry centimetre: the true drift shrunk by the scale, twice (distance and turn)
    assert math.degrees(fit.drift_rad_per_cm) * 100 == pytest.approx(-DRIFT_DEG_PER_M / (1 + SCALE) ** 2, abs=0.05)
    # the corrected increments dead-reckon the truth back
    inc = fit.increments(odo)
    P = [truth[0]]
    for d in inc:
        P.append(se2.compose(P[-1], d))
    assert _ape(np.array(P), truth) < 2.0
    # and against noisy tracked poses the fit is still near
    fit2 = loop_closure.fit_odometry_errors(odo, _tracked(truth))
    assert abs(fit2.turn - fit.turn) < 0.01
    assert abs(math.degrees(fit2.drift_rad_per_cm - fit.drift_rad_per_cm) * 100) < 0.3


def test_no_straight_stretches_no_fit():
    # turning all the time: no stretch begins on straight driving, so nothing is fitted
    th = np.radians(np.arange(200) * 2.0)
    P = np.column_stack([100 * np.cos(th), 100 * np.sin(th), th + math.pi / 2])
    fit = loop_closure.fit_odometry_errors(_odometry(P), P)
    assert fit == loop_closure.OdometryErrors()
    # and no fit means the tracked chain, not the raw odometry's
    pytest.importorskip("gtsam")
    g, errors = loop_closure.build_graph(P, [], loop_closure.LoopClosureSettings(calibration="windows"),
                                         odometry=_odometry(P))
    assert errors.windows == 0 and len(g.edges) == len(P) - 1
    assert np.allclose(g.edges[5].measurement, se2.between(P[5], P[6]))
    # a tracker gone astray (poses turning half as fast as the odometry) is no odometry error
    truth = _loop()
    wild = truth.copy()
    wild[:, 2] = 0.5 * np.unwrap(truth[:, 2])
    assert loop_closure.fit_odometry_errors(truth, wild).windows == 0
    assert loop_closure.fit_odometry_errors(np.full((50, 3), np.nan), P[:50]).windows == 0
    with pytest.raises(ValueError, match="3 odometry poses for 4"):
        loop_closure.fit_odometry_errors(np.zeros((3, 3)), np.zeros((4, 3)))


def _old_scheme(tracked, closures):
    """The chain of the tracked increments, as loop closure had it."""
    g = PoseGraph(tracked)
    g.add_odometry_chain()
    for e in closures:
        g.add_edge(e.i, e.j, e.measurement, e.covariance, "loop", e.score)
    return g.optimize()


def test_the_calibrated_odometry_chain_lowers_the_ape_of_the_tracked_chain():
    pytest.importorskip("gtsam")
    truth = _loop()
    odo = _odometry(truth, noise=math.radians(0.02))
    closures = _closures(truth, int(300 / 4))
    old, new = [], []
    for seed in range(2, 10):  # one draw of the wander can favour either: over eight
        tracked = _tracked(truth, seed)
        old.append(_ape(_old_scheme(tracked, closures), truth))
        graph, fit = loop_closure.build_graph(tracked, closures, STRETCHES, odometry=odo)
        assert fit is not None and fit.windows > 30
        new.append(_ape(graph.optimize(), truth))
    assert np.mean(old) > 5.0
    assert np.mean(new) < 0.65 * np.mean(old), (old, new)
    tracked = _tracked(truth)
    # without calibration the raw odometry chain is far worse: the fit is what makes it work
    raw_graph, none = loop_closure.build_graph(
        tracked, closures, loop_closure.LoopClosureSettings(calibrate_odometry=False), odometry=odo)
    assert none is None
    assert _ape(raw_graph.optimize(), truth) > 3 * max(new)
    # scans without odometry: the tracked chain as before
    holes = odo.copy()
    holes[10] = np.nan
    g3, none = loop_closure.build_graph(tracked, closures, odometry=holes)
    assert none is None and _ape(g3.optimize(), truth) == pytest.approx(old[0], abs=1e-6)


def test_new_settings_are_checked():
    with pytest.raises(ValueError, match="calibration_window_cm"):
        loop_closure.LoopClosureSettings(calibration_window_cm=0).validate()
    with pytest.raises(ValueError, match="track_edge_scans"):
        loop_closure.LoopClosureSettings(track_edge_scans=-1).validate()
    with pytest.raises(ValueError, match="2 odometry poses for 3"):
        loop_closure.build_graph(np.zeros((3, 3)), [], odometry=np.zeros((2, 3)))
