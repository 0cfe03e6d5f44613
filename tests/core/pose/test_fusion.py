"""The adaptive fusion: matches averaged over time, the odometry's systematic errors learnt."""

import math

import numpy as np
import pytest

from irmap_gui.core.pose import se2
from irmap_gui.core.pose.fusion import AdaptiveFusion, AdaptiveSettings

MATCH_STD = np.array([2.0, 2.0, math.radians(0.85)])  # a match of 30-60 returns: about a degree
#: what the matcher says of itself: half the true spread
REPORTED_COV = np.diag((0.5 * MATCH_STD) ** 2)


def _path(laps=3):
    """True increments: 2 m straight in 5 cm steps, a 90 deg turn on the spot in 3 deg steps, over and over."""
    incs = []
    for _ in range(4 * laps):
        incs += [np.array([5.0, 0.0, 0.0])] * 40
        incs += [np.array([0.0, 0.0, math.radians(3.0)])] * 30
    return incs


def _odometry(inc, scale=0.0, drift_deg_per_m=0.0):
    """What an odometry with a wheel scale error and a heading drift reads for a true increment."""
    ds = math.hypot(inc[0], inc[1])
    return np.array([inc[0] * (1 + scale), inc[1] * (1 + scale),
                     inc[2] * (1 + scale) + math.radians(drift_deg_per_m) * ds / 100.0])


def _run(scale=0.0, drift=0.0, seed=3, settings=None):
    rng = np.random.default_rng(seed)
    f = AdaptiveFusion(settings)
    truth = np.zeros(3)
    f.start(truth)
    errors = []
    for inc in _path():
        truth = se2.compose(truth, inc)
        f.predict(_odometry(inc, scale, drift))
        z = truth + rng.standard_normal(3) * MATCH_STD
        pose = f.update(z, REPORTED_COV)
        errors.append(float(se2.wrap(pose[2] - truth[2])))
    return np.degrees(np.array(errors)), f


def test_with_exact_odometry_the_heading_is_far_better_than_one_match():
    err, f = _run()
    spread = math.degrees(MATCH_STD[2])
    late = err[200:]
    assert np.sqrt(np.mean(late ** 2)) < 0.35 * spread
    # nothing to learn: the drift and scale stay near exact
    assert abs(f.drift_deg_per_m) < 0.3
    assert abs(f.scale - 1.0) < 0.01
    # the matcher's covariance is half the truth: the learnt factor finds the difference (4 in
    # variance; a little more, since the inflated gain leaves the residuals wider than optimal)
    assert np.all((f.r_scale > 3.0) & (f.r_scale < 7.0))


def test_taking_each_match_would_not_pass():
    """The bar above is one a filter that follows the matches fails: it is not met by construction."""
    s = AdaptiveSettings(heading_var_floor=1e-3, heading_var_init=1e-3, r_floor=0.1, r_init=0.1)
    err, _ = _run(settings=s)
    assert np.sqrt(np.mean(err[200:] ** 2)) > 0.35 * math.degrees(MATCH_STD[2])


def test_a_steady_drift_is_learnt_and_followed():
    scale, drift = 0.05, 2.0  # 5 % long, 2 deg/m counter-clockwise
    err, f = _run(scale, drift)
    # the odometry alone would be off by its drift times the path and its turn scale times the turns
    assert math.radians(drift) * 24.0 + scale * 12 * math.pi / 2 > math.radians(60.0)
    late = err[300:]
    assert np.sqrt(np.mean(late ** 2)) < 0.5 * math.degrees(MATCH_STD[2])
    assert f.scale == pytest.approx(1 / 1.05, abs=0.01)
    assert f.turn_scale == pytest.approx(1 / 1.05, abs=0.01)
    assert f.drift_deg_per_m == pytest.approx(-drift / 1.05, abs=0.4)


def test_settings_are_checked():
    with pytest.raises(ValueError, match="forgetting"):
        AdaptiveSettings(forgetting=1.0).validate()
    with pytest.raises(ValueError, match="lag"):
        AdaptiveSettings(lag=1).validate()
