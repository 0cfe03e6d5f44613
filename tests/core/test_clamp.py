"""``MapperSettings.bayes_clamp_high``: the Bayesian map's upper bound of a cell's log-odds."""

import math

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.scan import Pose
from irmap_gui.core.settings import SettingsError
from irmap_gui.core.spec import PB9_01

START = Pose(330.0, -330.0, 0.0)


def _wall_scans(settings, n=40):
    """A flat surface 100 cm ahead of the centre beam, seen ``n`` times."""
    m = Mapper(settings, spec=PB9_01)
    ranges = np.full(m.n_beams, np.nan)
    ranges[40:51] = 100.0
    for _ in range(n):
        m.step(START, ranges)
    return m


def test_the_bayesian_map_is_not_held_at_octomaps_high_clamp():
    lo, hi = MapperSettings().clamp_logodds
    new = _wall_scans(MapperSettings())
    old = _wall_scans(MapperSettings(bayes_clamp_high=None))
    assert new.grid.log_odds.max() > hi + 5.0  # evidence keeps adding up, as in eq. 7
    assert old.grid.log_odds.max() == pytest.approx(hi)
    assert new.grid.log_odds.min() >= lo and old.grid.log_odds.min() >= lo  # the low bound is kept
    assert new.grid.log_odds.max() <= 50.0


@pytest.mark.parametrize("mapping", ["direct", "inverse"])
def test_direct_and_inverse_keep_their_clamp(mapping):
    a = _wall_scans(MapperSettings(mapping=mapping), 10)
    b = _wall_scans(MapperSettings(mapping=mapping, bayes_clamp_high=None), 10)
    np.testing.assert_array_equal(a.grid.log_odds, b.grid.log_odds)
    assert a.grid.log_odds.max() <= MapperSettings().clamp_logodds[1]
    assert MapperSettings(mapping=mapping).clamp_for_mapping == MapperSettings().clamp_logodds


def test_settings_saved_before_the_field_map_as_they_did():
    d = MapperSettings().to_dict()
    assert d["bayes_clamp_high"] == 50.0
    assert MapperSettings.from_dict(d).bayes_clamp_high == 50.0
    del d["bayes_clamp_high"]
    s = MapperSettings.from_dict(d)
    assert s.bayes_clamp_high is None
    assert s.clamp_for_mapping == tuple(s.clamp_logodds)
    assert MapperSettings.from_dict(s.to_dict()) == s


@pytest.mark.parametrize("value", [0.0, -1.0, 50.5, math.inf, math.nan, "3"])
def test_a_bad_bound_is_named(value):
    with pytest.raises(SettingsError) as info:
        MapperSettings(bayes_clamp_high=value).validate()
    assert info.value.field == "bayes_clamp_high"
