"""The mapper (irmap_gui.core.mapper): settings, local window, readings and poses
of every kind, growth, the three mappings, state save/restore."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from irmap_gui.core import kernels
from irmap_gui.core.corrector import PAPER_CORRECTOR, IdentityCorrector
from irmap_gui.core.mapper import (EMPTY_REGION, Mapper, MapperSettings, Region, logit,
                                   settings_with)
from irmap_gui.core.scan import Pose
from irmap_gui.core.spec import MountPose, PB9_01, SensorSpec

N = 91
START = Pose(330.0, -330.0, 0.0)


def _path(n, seed, centre=(875.0, -875.0), spread=8.0):
    rng = np.random.default_rng(seed)
    xy = np.array(centre) + np.cumsum(rng.normal(0, spread, (n, 2)), axis=0)
    poses = np.column_stack([xy, np.cumsum(rng.normal(0, 0.1, n))])
    ranges = rng.uniform(10.0, 300.0, (n, N))
    return poses, ranges


# -- settings --------------------------------------------------------------------------

def test_defaults_are_table_ii():
    s = MapperSettings().validate()
    assert s.grid_cells == 351 and s.window_cells == 121 and s.window_half == 60
    m = Mapper(spec=PB9_01)
    assert m.grid.shape == (351, 351)
    assert (m.grid.x0_cm, m.grid.y0_cm) == (0.0, 0.0)
    assert m.settings.clamp_logodds == pytest.approx((logit(0.12), logit(0.97)))


@pytest.mark.parametrize("changes,cells", [
    (dict(r_max_cm=400.0), 161),
    (dict(cell_cm=2.5), 241),
    (dict(r_max_cm=302.6), 123),
    (dict(cell_cm=10.0), 61),
])
def test_window_grows_with_reach(changes, cells):
    assert MapperSettings(**changes).window_cells == cells


@settings(max_examples=30, deadline=None)
@given(r_max=st.floats(20.0, 500.0), cell=st.floats(1.0, 20.0), fu=st.floats(0, 1), fv=st.floats(0, 1))
def test_window_covers_every_cell_in_reach(r_max, cell, fu, fv):
    """Brute force: from a sensor anywhere in the centre cell, every cell whose
    centre lies closer than R_max is inside the window, and the window is no
    larger than that needs (some sensor position reaches its edge row)."""
    s = MapperSettings(r_max_cm=r_max, cell_cm=cell)
    h = s.window_half
    offs = np.arange(-h - 2, h + 3)
    dx = (offs + 0.5 - fu) * cell  # centre of column offset minus the sensor
    reach = np.abs(dx) < r_max
    assert np.all(np.abs(offs[reach]) <= h)
    # the worst case (sensor on the cell's edge) reaches offset h
    assert (h - 0.5) * cell < r_max or h == 0


@pytest.mark.parametrize("field,value", [
    ("cell_cm", 0.0), ("cell_cm", -5.0), ("cell_cm", float("nan")), ("cell_cm", "5"),
    ("size_cm", 1.0), ("size_cm", float("inf")),
    ("alpha", 1.0), ("alpha", -0.01), ("alpha", float("nan")),
    ("r_max_cm", 0.0), ("r_max_cm", 1e9),
    ("clamp_logodds", (1.0, 2.0)), ("clamp_logodds", (-1.0, float("inf"))), ("clamp_logodds", 3.0),
    ("mapping", "fast"), ("correction", "magic"), ("no_return", "maybe"),
    ("inverse_hit", 0.4), ("inverse_miss", 0.6),
    ("max_size_cm", 10.0), ("origin_cm", (0.0, float("nan"))), ("origin_cm", "here"),
    ("mount", MountPose(x_cm=float("nan"))), ("mount", MountPose(x_cm=500.0)),
])
def test_every_bad_setting_is_named(field, value):
    with pytest.raises(ValueError, match=field.split("_")[0]):
        MapperSettings(**{field: value}).validate()
    with pytest.raises(ValueError):
        Mapper(MapperSettings(**{field: value}), spec=PB9_01)


def test_settings_round_trip_through_a_dict():
    s = MapperSettings(alpha=0.3, mapping="inverse", mount=MountPose(10.0, 2.0, 0.1))
    assert MapperSettings.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError, match="unknown"):
        MapperSettings.from_dict({"alhpa": 0.3})
    assert settings_with(s, alpha=0.2).alpha == 0.2


def test_sigma_coefficients_must_be_positive_over_the_range():
    with pytest.raises(ValueError, match="sigma"):
        Mapper(spec=SensorSpec(sigma_coeffs=(0.0, -0.01, 1.0)))  # sigma(300) < 0


# -- readings and poses ----------------------------------------------------------------

def test_first_scan_at_the_start_pose_needs_no_growth():
    m = Mapper(spec=PB9_01)
    region = m.step(START, np.full(N, 150.0))
    assert not m.last_grew and m.grid.shape == (351, 351)
    assert not region.empty
    w = m.window(START)
    assert w == (66 - 60, 66 + 61, 68 - 60, 68 + 61)  # sensor 12 cm ahead: column 68
    assert m.stats.scans == 1 and m.stats.beams_returned == N


def test_bad_readings_never_reach_the_grid():
    m = Mapper(spec=PB9_01)
    ranges = np.full(N, 150.0)
    ranges[:10] = [np.nan, -5.0, 0.0, np.inf, -np.inf, 1e9, 601.0, 1e-300, np.nan, 5e300]
    m.step(START, ranges)
    assert np.all(np.isfinite(m.grid.log_odds))
    lo, hi = m.settings.clamp_logodds
    assert m.grid.log_odds.min() >= lo and m.grid.log_odds.max() <= hi
    # NaN = no return; -5, 0, +-inf, 1e9, 601 (> 2 R_max), 5e300: invalid;
    # 1e-300 is positive but the network maps it below zero: invalid too
    assert PAPER_CORRECTOR.correct_cm(1e-300) < 0
    assert m.stats.beams_invalid == 8
    assert m.stats.beams_no_return == 2
    assert m.stats.beams_returned == N - 10
    kind = m.last_beam_kind
    assert kind[0] == kernels.BEAM_NO_RETURN and kind[1] == kernels.BEAM_SKIP
    assert np.isnan(m.last_corrected_cm[1])


def test_bad_scan_shape_is_an_error():
    with pytest.raises(ValueError, match="91 ranges"):
        Mapper(spec=PB9_01).step(START, np.full(90, 100.0))
    with pytest.raises(ValueError, match="pose"):
        Mapper(spec=PB9_01).step("here", np.full(N, 100.0))
    with pytest.raises(ValueError, match="ranges must be numbers"):
        Mapper(spec=PB9_01).step(START, ["far"] * N)
    with pytest.raises(ValueError, match="one scan of ranges per pose"):
        Mapper(spec=PB9_01).run([START, START], np.full((3, N), 100.0))


@pytest.mark.parametrize("pose", [None, (np.nan, 0.0, 0.0), (0.0, np.inf, 0.0), (300.0, -300.0, np.nan),
                                  (1e8, -1e8, 0.0), (1e300, 0.0, 0.0)])
def test_bad_poses_skip_the_scan(pose):
    m = Mapper(spec=PB9_01)
    before = m.grid.log_odds.copy()
    assert m.step(pose, np.full(N, 100.0)) == EMPTY_REGION
    assert m.stats.scans_skipped == 1 and m.stats.scans == 0
    np.testing.assert_array_equal(m.grid.log_odds, before)
    # and in a batch
    m.run([pose, START], np.full((2, N), 100.0))
    assert m.stats.scans_skipped == 2 and m.stats.scans == 1


@settings(max_examples=25, deadline=None)
@given(x=st.floats(-1e4, 1e4), y=st.floats(-1e4, 1e4), theta=st.floats(-10, 10),
       ranges=st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                                 st.floats(-10, 700)), min_size=N, max_size=N))
def test_anything_finite_in_anything_finite_out(x, y, theta, ranges):
    m = Mapper(MapperSettings(max_size_cm=25000.0), spec=PB9_01)
    m.step((x, y, theta), ranges)
    assert np.all(np.isfinite(m.grid.log_odds))
    s = m.stats
    assert s.beams_returned + s.beams_no_return + s.beams_invalid == N * (s.scans + s.scans_skipped) \
        or s.scans_skipped == 1


# -- growth ----------------------------------------------------------------------------

def test_scans_past_the_edge_grow_the_grid_and_keep_the_evidence():
    poses, ranges = _path(40, seed=5, centre=(60.0, -60.0), spread=3.0)
    small = Mapper(spec=PB9_01)
    for p, r in zip(poses, ranges):
        small.step(p, r)
    assert small.stats.grid_growths >= 1 and small.grid.shape[0] > 351
    assert small.grid.x0_cm < 0 and small.grid.y0_cm > 0
    assert (small.grid.shape[0] - 351) % 64 == 0
    # the same scans into a grid that was large enough from the start
    big = Mapper(MapperSettings(size_cm=3000.0, origin_cm=(-1000.0, 1000.0)), spec=PB9_01)
    big.run(poses, ranges)
    assert big.stats.grid_growths == 0
    rows, cols = np.nonzero(small.grid.counts)
    x, y = small.grid.cell_to_world(rows, cols)
    bi, bj = big.grid.world_to_cell(x, y)
    np.testing.assert_array_equal(small.grid.counts[rows, cols], big.grid.counts[bi, bj])
    np.testing.assert_allclose(small.grid.log_odds[rows, cols], big.grid.log_odds[bi, bj],
                               rtol=1e-9, atol=1e-9)
    assert int(small.grid.counts.sum()) == int(big.grid.counts.sum())


def test_region_after_growth_is_in_the_new_indices():
    m = Mapper(spec=PB9_01)
    m.step(START, np.full(N, 200.0))
    gen = m.grid_generation
    before = m.grid.log_odds.copy()
    region = m.step((40.0, -40.0, math.pi), np.full(N, 200.0))
    assert m.last_grew and m.grid_generation > gen
    changed = np.ones(m.grid.shape, bool)
    d_row, d_col = m._last_shift
    changed[d_row:d_row + 351, d_col:d_col + 351] = m.grid.log_odds[d_row:d_row + 351, d_col:d_col + 351] != before
    rows, cols = np.nonzero(changed & (m.grid.counts > 0))
    assert rows.min() >= region.row0 and rows.max() < region.row1
    assert cols.min() >= region.col0 and cols.max() < region.col1


def test_run_that_grows_matches_steps():
    poses, ranges = _path(30, seed=8, centre=(100.0, -100.0), spread=20.0)
    a, b = Mapper(spec=PB9_01), Mapper(spec=PB9_01)
    for p, r in zip(poses, ranges):
        a.step(p, r)
    region = b.run(poses, ranges)
    assert a.grid.shape == b.grid.shape and (a.grid.x0_cm, a.grid.y0_cm) == (b.grid.x0_cm, b.grid.y0_cm)
    np.testing.assert_array_equal(a.grid.log_odds, b.grid.log_odds)
    rows, cols = np.nonzero(b.grid.counts)
    assert rows.min() >= region.row0 and rows.max() < region.row1
    assert cols.min() >= region.col0 and cols.max() < region.col1


# -- the model's rules -----------------------------------------------------------------

def test_no_return_rules():
    ranges = np.full(N, np.nan)
    passed = Mapper(MapperSettings(no_return="pass"), spec=PB9_01)
    passed.step(START, ranges)
    lo = passed.grid.log_odds
    assert lo.max() == 0.0 and lo.min() < 0.0  # only evidence of free space
    sx, sy, _ = passed.sensor_pose(START)
    rows, cols = np.nonzero(lo)
    x, y = passed.grid.cell_to_world(rows, cols)
    assert np.hypot(x - sx, y - sy).max() < 300.0
    assert np.hypot(x - sx, y - sy).max() > 290.0
    skipped = Mapper(MapperSettings(no_return="skip"), spec=PB9_01)
    skipped.step(START, ranges)
    assert np.all(skipped.grid.log_odds == 0) and np.all(skipped.grid.counts == 0)
    assert skipped.stats.beams_no_return == N
    # a corrected reading at or beyond R_max is a no return
    far = Mapper(MapperSettings(correction="raw"), spec=PB9_01)
    far.step(START, np.full(N, 300.0))
    assert far.stats.beams_no_return == N and far.grid.log_odds.max() == 0.0


def test_correction_nn_and_raw():
    raw = np.linspace(20.0, 280.0, N)
    nn = Mapper(spec=PB9_01)
    nn.step(START, raw)
    np.testing.assert_allclose(nn.last_corrected_cm, PAPER_CORRECTOR.correct_cm(raw), rtol=1e-12)
    np.testing.assert_array_equal(nn.last_raw_cm, raw)
    plain = Mapper(MapperSettings(correction="raw"), spec=PB9_01)
    plain.step(START, raw)
    np.testing.assert_array_equal(plain.last_corrected_cm, raw)
    assert not np.array_equal(nn.grid.log_odds, plain.grid.log_odds)
    # a corrector that is not the network class goes through correct_cm
    ident = Mapper(spec=PB9_01, corrector=IdentityCorrector())
    ident.step(START, raw)
    np.testing.assert_allclose(ident.grid.log_odds, plain.grid.log_odds, rtol=1e-12, atol=1e-12)


def test_whole_millimetre_table_gives_the_networks_bits():
    m = Mapper(spec=PB9_01)
    mm = np.arange(50, 6001, 7) / 10.0
    corrected, kind = m.classify(np.resize(mm, (len(mm) // N + 1) * N).reshape(-1, N))
    out = np.empty_like(mm)
    c = PAPER_CORRECTOR
    kernels.nn_correct_cm(mm, c.W1, c.b1, c.W2, c.b2, c.W3, c.b3, out)
    np.testing.assert_array_equal(corrected.reshape(-1)[:mm.size], out)


def test_counts_are_beams_per_cell_and_the_sensor_cell_is_crossed_by_all():
    m = Mapper(MapperSettings(correction="raw"), spec=PB9_01)
    m.step(START, np.full(N, 100.0))
    sensor_cell = m.grid.world_to_cell(*m.sensor_pose(START)[:2])
    assert m.grid.counts[sensor_cell] == N
    assert m.grid.counts.max() == N


def test_inverse_mapping_uses_octomap_numbers():
    s = MapperSettings(mapping="inverse", correction="raw")
    m = Mapper(s, spec=PB9_01)
    m.step(START, np.full(N, 100.0))
    vals = set(np.unique(m.grid.log_odds).round(12))
    assert vals <= {0.0, round(logit(0.4), 12), round(logit(0.7), 12)}
    assert round(logit(0.7), 12) in vals and round(logit(0.4), 12) in vals
    # the sensor cell is crossed by all 91 beams but updated once per scan
    sensor_cell = m.grid.world_to_cell(*m.sensor_pose(START)[:2])
    assert m.grid.log_odds[sensor_cell] == pytest.approx(logit(0.4))
    for _ in range(20):
        m.step(START, np.full(N, 100.0))
    assert m.grid.log_odds[sensor_cell] == pytest.approx(logit(0.12))
    assert m.grid.log_odds.max() == pytest.approx(logit(0.97))


def test_direct_mapping_writes_readings_straight_in():
    m = Mapper(MapperSettings(mapping="direct", correction="raw"), spec=PB9_01)
    lo, hi = m.settings.clamp_logodds
    m.step(START, np.full(N, 100.0))
    assert set(np.unique(m.grid.log_odds)) == {lo, 0.0, hi}
    hits = np.argwhere(m.grid.log_odds == hi)
    x, y = m.grid.cell_to_world(hits[:, 0], hits[:, 1])
    sx, sy, _ = m.sensor_pose(START)
    assert np.all(np.abs(np.hypot(x - sx, y - sy) - 100.0) < 5.0)
    # a reading stays plotted: a later scan whose beams pass the cells at
    # 100 cm leaves them occupied, and frees only the cells no reading marked
    m.step(START, np.full(N, 200.0))
    assert np.all(m.grid.log_odds[hits[:, 0], hits[:, 1]] == hi)
    hits2 = np.argwhere(m.grid.log_odds == hi)
    x2, y2 = m.grid.cell_to_world(hits2[:, 0], hits2[:, 1])
    d2 = np.hypot(x2 - sx, y2 - sy)
    assert np.all((np.abs(d2 - 100.0) < 5.0) | (np.abs(d2 - 200.0) < 5.0))
    assert np.any(np.abs(d2 - 200.0) < 5.0)
    frees = np.argwhere(m.grid.log_odds == lo)
    xf, yf = m.grid.cell_to_world(frees[:, 0], frees[:, 1])
    assert np.any(np.abs(np.hypot(xf - sx, yf - sy) - 150.0) < 5.0)
    # no returns change nothing
    before = m.grid.log_odds.copy()
    m.step(START, np.full(N, np.nan))
    np.testing.assert_array_equal(m.grid.log_odds, before)


def test_bayes_builds_a_wall():
    """Forty scans of a straight wall 150 cm ahead: the wall's cells end up
    likely occupied and the cells in front of it free."""
    m = Mapper(MapperSettings(correction="raw"), spec=PB9_01)
    sx, sy, _ = m.sensor_pose(START)
    angles = m.spec.beam_angles_rad
    ranges = np.where(np.abs(angles) < 0.9, 150.0 / np.cos(angles), np.nan)
    for _ in range(40):
        m.step(START, ranges)
    p = m.grid.probability()
    wall = m.grid.world_to_cell(sx + 150.0, sy)
    front = m.grid.world_to_cell(sx + 100.0, sy)
    assert p[wall] > 0.9 and p[front] < 0.15


# -- state -----------------------------------------------------------------------------

def test_state_round_trip_and_copy_continue_bit_for_bit():
    poses, ranges = _path(40, seed=6)
    a = Mapper(spec=PB9_01)
    a.run(poses[:20], ranges[:20])
    state = a.get_state()
    b = Mapper(spec=PB9_01)
    b.set_state(state)
    c = a.copy()
    for m in (a, b, c):
        m.run(poses[20:], ranges[20:])
    np.testing.assert_array_equal(a.grid.log_odds, b.grid.log_odds)
    np.testing.assert_array_equal(a.grid.log_odds, c.grid.log_odds)
    np.testing.assert_array_equal(a.grid.counts, b.grid.counts)
    assert a.stats == b.stats == c.stats
    # the saved state is a copy
    assert not np.array_equal(state["log_odds"], a.grid.log_odds)


def _brute_box(lo, co):
    rows, cols = np.nonzero((co != 0) | (lo != 0.0))
    if not len(rows):
        return (0, 0, 0, 0)
    return (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(1, 40), st.integers(0, 2**32 - 1), st.floats(0.0, 0.2))
def test_observed_box_is_the_box_of_the_cells_unlike_an_empty_grid(h, w, seed, density):
    rng = np.random.default_rng(seed)
    lo = np.where(rng.random((h, w)) < density, rng.normal(size=(h, w)), 0.0)
    co = np.where(rng.random((h, w)) < density, rng.integers(1, 9, (h, w)), 0).astype(np.uint32)
    out = np.full(4, -7, np.int64)
    kernels.observed_box(lo, co, out)
    assert tuple(out) == _brute_box(lo, co)


def test_a_compact_state_is_the_same_state_in_less_memory():
    poses, ranges = _path(40, seed=6)
    a = Mapper(MapperSettings(size_cm=6000.0, origin_cm=(-2000.0, 2000.0)), spec=PB9_01)
    a.run(poses[:20], ranges[:20])
    full, compact = a.get_state(), a.get_state(compact=True)
    assert compact["shape"] == a.grid.shape
    assert compact["box"] == _brute_box(a.grid.log_odds, a.grid.counts)
    assert compact["log_odds"].nbytes * 10 < full["log_odds"].nbytes
    b = Mapper(a.settings, spec=PB9_01)
    b.set_state(compact)
    np.testing.assert_array_equal(b.grid.log_odds, a.grid.log_odds)
    np.testing.assert_array_equal(b.grid.counts, a.grid.counts)
    assert (b.grid.x0_cm, b.grid.y0_cm) == (a.grid.x0_cm, a.grid.y0_cm) and b.stats == a.stats
    for m in (a, b):
        m.run(poses[20:], ranges[20:])
    np.testing.assert_array_equal(b.grid.log_odds, a.grid.log_odds)
    # an empty map: an empty box, and back to an empty map
    e = Mapper(a.settings, spec=PB9_01).get_state(compact=True)
    assert e["box"] == (0, 0, 0, 0) and e["log_odds"].size == 0
    b.set_state(e)
    assert b.grid.shape == a.grid.shape and not b.grid.log_odds.any() and not b.grid.counts.any()
    # a box that does not fit its grid or its arrays is refused, and the map kept
    before = b.grid.log_odds.copy()
    for bad in ({**compact, "box": (0, 10**6, 0, 5)}, {**compact, "box": (5, 2, 0, 5)},
                {**compact, "box": (0, 3, 0, 3)}, {**compact, "shape": "big"}):
        with pytest.raises(ValueError, match="box|shape"):
            b.set_state(bad)
    np.testing.assert_array_equal(b.grid.log_odds, before)


def test_set_state_rejects_nonsense():
    m = Mapper(spec=PB9_01)
    good = m.get_state()
    with pytest.raises(ValueError, match="incomplete"):
        m.set_state({"log_odds": good["log_odds"]})
    with pytest.raises(ValueError, match="shape"):
        m.set_state({**good, "counts": np.zeros((3, 3), np.uint32)})
    bad = {**good, "log_odds": good["log_odds"].copy()}
    bad["log_odds"][0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        m.set_state(bad)
    with pytest.raises(ValueError, match="cells of"):
        m.set_state({**good, "cell_cm": 10.0})


def test_reset_empties_the_map():
    m = Mapper(spec=PB9_01)
    m.step(START, np.full(N, 120.0))
    m.step((40.0, -40.0, 0.0), np.full(N, 120.0))
    m.reset()
    assert m.grid.shape == (351, 351) and not m.grid.log_odds.any() and not m.grid.counts.any()
    assert m.stats.scans == 0 and m.local_map() == (None, None)


def test_region_helpers():
    r = Region(2, 5, 3, 9)
    assert not r.empty and r.slices == (slice(2, 5), slice(3, 9))
    assert r.union(EMPTY_REGION) == r and EMPTY_REGION.union(r) == r
    assert r.union(Region(0, 3, 8, 12)) == (0, 5, 3, 12)
    assert r.shifted(1, 2) == (3, 6, 5, 11)


@pytest.mark.parametrize("mapping", ["inverse", "direct"])
def test_local_map_of_the_baselines_is_what_was_written(mapping):
    m = Mapper(MapperSettings(mapping=mapping, correction="raw", clamp_logodds=(-50.0, 50.0)), spec=PB9_01)
    m.step(START, np.full(N, 120.0))
    before = m.grid.log_odds.copy()
    m.step((335.0, -330.0, 0.05), np.full(N, 140.0))
    region, local = m.local_map()
    touched = local != 0
    assert touched.any()
    if mapping == "inverse":
        assert set(np.unique(local[touched]).round(12)) == {round(logit(0.4), 12), round(logit(0.7), 12)}
        np.testing.assert_allclose(m.grid.log_odds[region.slices] - before[region.slices], local, atol=1e-12)
    else:
        assert set(np.unique(local[touched])) == {-50.0, 50.0}
        # a cell an earlier reading marked stays occupied; the rest is what this scan wrote
        kept = before[region.slices][touched] == 50.0
        assert kept.any()
        expected = np.where(kept, 50.0, local[touched])
        np.testing.assert_array_equal(m.grid.log_odds[region.slices][touched], expected)
