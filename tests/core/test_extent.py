"""``MapperSettings.extent_sigma``: how far behind a reading the Bayesian mapping reaches."""

import hashlib
from dataclasses import replace
import math

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.scan import Pose
from irmap_gui.core.sensor_model import ray_likelihood_ratios
from irmap_gui.core.settings import SettingsError
from irmap_gui.core.spec import PB9_01

from tests.short_logs import SAMPLE_LOG

START = Pose(330.0, -330.0, 0.0)
BEAM = 45  # the centre beam
Z = 250.0  # sigma 6.6 cm: 1, 2 and 3 sigma end in different cells


@pytest.mark.parametrize("value", [-0.1, 4.1, math.nan, math.inf, "2", True])
def test_the_extent_is_validated(value):
    with pytest.raises(SettingsError) as info:
        MapperSettings(extent_sigma=value).validate()
    assert info.value.field == "extent_sigma"


@pytest.mark.parametrize("value", [0.0, 0.5, 1, 2.0, 4.0])
def test_an_extent_in_range_is_kept_through_a_dict(value):
    s = MapperSettings(extent_sigma=value).validate()
    assert MapperSettings.from_dict(s.to_dict()).extent_sigma == value


def test_settings_saved_without_the_extent_load_with_two_sigma():
    d = MapperSettings().to_dict()
    del d["extent_sigma"]
    assert MapperSettings.from_dict(d).extent_sigma == 2.0
    assert MapperSettings.from_dict(d) == MapperSettings()


def _one_beam(extent):
    m = Mapper(MapperSettings(correction="raw", extent_sigma=extent), spec=PB9_01)
    ranges = np.full(m.n_beams, np.nan)
    ranges[BEAM] = Z
    m.step(START, ranges)
    return m


def test_a_smaller_extent_updates_fewer_cells_behind_the_reading():
    updated = {}
    for k in (0.0, 1.0, 2.0, 3.0):
        m = _one_beam(k)
        rows, cols, r = m.beam_cells(START, BEAM, Z)
        changed = np.argwhere(m.grid.counts > 0)
        # the kernel updates exactly the cells the mapper says the beam covers...
        assert {tuple(c) for c in changed} == set(zip(rows.tolist(), cols.tolist()))
        # ...with the sensor model's ratios over those cells (empty grid: p = 0.5)
        ratios = ray_likelihood_ratios(r, Z, np.full(len(r), 0.5), m.settings.alpha,
                                       m.settings.r_max_cm, m.spec.sigma_coeffs)
        lo, hi = m.settings.clamp_logodds
        np.testing.assert_allclose(m.grid.log_odds[rows, cols], np.clip(np.log(ratios), lo, hi),
                                   rtol=1e-9, atol=1e-12)
        sigma = np.polyval(m.spec.sigma_coeffs, Z)
        # the cells reach into z + k sigma and no further than one cell past it
        assert r.max() <= Z + k * sigma + m.settings.cell_cm
        assert r.max() >= Z + k * sigma - m.settings.cell_cm
        updated[k] = {c for c, d in zip(zip(rows.tolist(), cols.tolist()), r) if d > Z}
    assert updated[0.0] < updated[1.0] < updated[2.0] < updated[3.0]


def test_two_sigma_maps_a_replay_bit_for_bit_as_before():
    """The first 150 scans of the bundled log, default settings: the log-odds
    and counts recorded when the extent was the constant 2 sigma."""
    from irmap_gui.store.replay import Replay

    replay = Replay(SAMPLE_LOG)
    d = MapperSettings().to_dict()
    del d["extent_sigma"], d["bayes_clamp_high"], d["deskew"]  # as a session saved before the fields existed
    maps = []
    old = MapperSettings(bayes_clamp_high=None, deskew=False)  # the clamp of that time, no deskew
    for settings in (old, replace(old, extent_sigma=2.0), MapperSettings.from_dict(d)):
        m = Mapper(settings, spec=PB9_01)
        for scan in replay.iter_scans(0, 150):
            if scan.pose is not None:
                m.step(scan.pose, scan.ranges_cm)
        maps.append(m.grid)
    lo = np.ascontiguousarray(maps[0].log_odds)
    assert hashlib.sha256(lo.tobytes()).hexdigest() == (
        "afb6213d868ef8f77cc46b8ee783fff18a9253c106cef2b8c3b2cdcf197ebc06")
    assert hashlib.sha256(np.ascontiguousarray(maps[0].counts).tobytes()).hexdigest() == (
        "c15ad2ce5d7095e5debe6dd25f08a68f2bfae03590b96e1cf875ca4f3ebb96a7")
    for g in maps[1:]:
        np.testing.assert_array_equal(g.log_odds, maps[0].log_odds)
        np.testing.assert_array_equal(g.counts, maps[0].counts)
    # and another extent does change the map
    m = Mapper(MapperSettings(extent_sigma=1.0), spec=PB9_01)
    for scan in replay.iter_scans(0, 150):
        if scan.pose is not None:
            m.step(scan.pose, scan.ranges_cm)
    assert not np.array_equal(m.grid.log_odds, maps[0].log_odds)
