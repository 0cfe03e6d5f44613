"""The dead band on the tracker's correction (TrackerSettings.deadband_*): held inside, the excess applied."""

import math

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper
from irmap_gui.core.pose import tracker
from irmap_gui.core.pose.matcher import MatchResult
from irmap_gui.core.spec import PB9_01


def _result(prior, offset):
    matched = np.asarray(prior, dtype=float) + np.asarray(offset, dtype=float)
    cov = np.diag([1e-6, 1e-6, 1e-10])  # a match far better than the prediction: K is the identity
    return MatchResult(matched, matched, np.asarray(prior, dtype=float), 0.9, cov, "ok", "", True)


def _tracker(**kw):
    tr = tracker.PoseTracker(Mapper(spec=PB9_01), tracker.TrackerSettings(**kw), map_scans=False)
    tr.covariance = np.diag([100.0, 100.0, math.radians(10.0) ** 2])
    return tr


def test_without_a_band_every_correction_is_applied():
    tr = _tracker()
    prior = np.array([10.0, 20.0, 0.3])
    pose = tr._fuse(prior, _result(prior, [1.0, 0.0, math.radians(0.2)]))
    np.testing.assert_allclose(pose - prior, [1.0, 0.0, math.radians(0.2)], atol=1e-6)


def test_corrections_inside_the_band_leave_the_prediction_and_the_excess_is_applied():
    tr = _tracker(deadband_deg=0.5, deadband_cm=2.0, deadband_smoothing=0.5)
    prior = np.array([0.0, 0.0, 0.0])
    # one match 0.8 deg off: smoothed to 0.4 deg, inside the band
    pose = tr._fuse(prior, _result(prior, [0.0, 0.0, math.radians(0.8)]))
    np.testing.assert_allclose(pose, prior, atol=1e-9)
    # again (the prediction as uncertain as before): 0.6 deg smoothed, 0.1 deg beyond the
    # band is applied, and taken off the smoothed sum
    tr.covariance = np.diag([100.0, 100.0, math.radians(10.0) ** 2])
    pose = tr._fuse(prior, _result(prior, [0.0, 0.0, math.radians(0.8)]))
    assert math.degrees(pose[2]) == pytest.approx(0.1, abs=1e-6)
    assert math.degrees(tr._innovation[2]) == pytest.approx(0.5, abs=1e-6)
    np.testing.assert_allclose(pose[:2], [0.0, 0.0], atol=1e-9)
    # translation: 6 cm smoothed to 3 cm, 1 cm beyond the 2 cm band, along the offset's direction
    tr2 = _tracker(deadband_deg=0.5, deadband_cm=2.0, deadband_smoothing=0.5)
    pose = tr2._fuse(prior, _result(prior, [6.0 * 0.6, 6.0 * 0.8, 0.0]))
    np.testing.assert_allclose(pose[:2], [0.6, 0.8], atol=1e-5)


@pytest.mark.parametrize("kw", [{"deadband_deg": -1.0}, {"deadband_cm": math.nan}, {"deadband_smoothing": 1.0}])
def test_nonsense_band_settings_are_refused(kw):
    with pytest.raises(ValueError, match="deadband"):
        tracker.TrackerSettings(**kw).validate()
