"""The occupancy grid's frame and growth (irmap_gui.core.grid)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from irmap_gui.core.grid import OccupancyGrid
from irmap_gui.core.snapshot import MapSnapshot


def test_default_frame_is_the_papers():
    g = OccupancyGrid()
    assert g.shape == (351, 351)
    assert g.log_odds.dtype == np.float64 and g.counts.dtype == np.uint32
    assert g.extent_cm == (-2.5, 1752.5, -1752.5, 2.5)
    # the start pose (330, -330) cm is the centre of cell (66, 66)
    assert g.world_to_cell(330.0, -330.0) == (66, 66)
    assert g.cell_to_world(66, 66) == (330.0, -330.0)
    # row 0 on top: y falls as the row grows; x grows with the column
    assert g.cell_to_world(0, 0) == (0.0, 0.0)
    assert g.cell_to_world(350, 350) == (1750.0, -1750.0)
    assert g.world_to_cell(1750.0, 0.0) == (0, 350)
    assert g.world_to_cell(0.0, -1750.0) == (350, 0)
    # edges: a cell is [centre - 2.5, centre + 2.5) in x, (.., ..] in y
    assert g.world_to_cell(2.4999, -2.4999) == (0, 0)
    assert g.world_to_cell(2.5, -2.5) == (1, 1)
    assert np.all(g.probability() == 0.5)


def test_frame_agrees_with_the_snapshot():
    g = OccupancyGrid((40, 50), 5.0, x0_cm=-100.0, y0_cm=80.0)
    snap = MapSnapshot(version=0, scan_index=0, log_odds=g.log_odds, counts=g.counts,
                       cell_cm=g.cell_cm, x0_cm=g.x0_cm, y0_cm=g.y0_cm)
    rng = np.random.default_rng(0)
    for x, y in rng.uniform(-200, 200, (200, 2)):
        assert snap.cell_of(x, y) == g.world_to_cell(x, y)


@settings(max_examples=100, deadline=None)
@given(x0=st.floats(-1e4, 1e4), y0=st.floats(-1e4, 1e4), cell=st.floats(0.5, 50.0),
       x=st.floats(-2e4, 2e4), y=st.floats(-2e4, 2e4))
def test_a_point_lies_in_its_cell(x0, y0, cell, x, y):
    g = OccupancyGrid((3, 3), cell, x0, y0)
    i, j = g.world_to_cell(x, y)
    cx, cy = g.cell_to_world(i, j)
    tol = 1e-9 * max(1.0, abs(x), abs(y), abs(x0), abs(y0))
    assert -cell / 2 - tol <= x - cx <= cell / 2 + tol
    assert -cell / 2 - tol <= y - cy <= cell / 2 + tol
    assert g.world_to_cell(*g.cell_to_world(i, j)) == (i, j)


def test_vectorised_lookups():
    g = OccupancyGrid()
    rows, cols = g.world_to_cell(np.array([330.0, 0.0]), np.array([-330.0, -1750.0]))
    np.testing.assert_array_equal(rows, [66, 350])
    np.testing.assert_array_equal(cols, [66, 0])
    x, y = g.cell_to_world(rows, cols)
    np.testing.assert_array_equal(x, [330.0, 0.0])
    np.testing.assert_array_equal(y, [-330.0, -1750.0])


@settings(max_examples=60, deadline=None)
@given(h=st.integers(1, 30), w=st.integers(1, 30), r0=st.integers(-100, 40), dr=st.integers(1, 60),
       c0=st.integers(-100, 40), dc=st.integers(1, 60), block=st.sampled_from([1, 7, 64]),
       seed=st.integers(0, 1000))
def test_growth_keeps_every_cell_and_its_world_position(h, w, r0, dr, c0, dc, block, seed):
    rng = np.random.default_rng(seed)
    g = OccupancyGrid((h, w), 5.0, x0_cm=12.5, y0_cm=-7.5)
    g.log_odds[:] = rng.normal(size=(h, w))
    g.counts[:] = rng.integers(0, 1000, (h, w))
    old = g.copy()
    d_row, d_col = g.grow_to_include(r0, r0 + dr, c0, c0 + dc, block=block)
    # the block now fits, in the new indices
    assert g.contains(r0 + d_row, r0 + dr + d_row, c0 + d_col, c0 + dc + d_col)
    # whole blocks only
    assert (g.shape[0] - h) % block == 0 and (g.shape[1] - w) % block == 0
    assert d_row % block == 0 and d_col % block == 0
    # every old cell keeps its value at the same world position
    for i, j in [(0, 0), (h - 1, w - 1), (h // 2, w // 3)]:
        xy = old.cell_to_world(i, j)
        ni, nj = g.world_to_cell(*xy)
        assert (ni, nj) == (i + d_row, j + d_col)
        assert g.log_odds[ni, nj] == old.log_odds[i, j]
        assert g.counts[ni, nj] == old.counts[i, j]
    np.testing.assert_array_equal(g.log_odds[d_row:d_row + h, d_col:d_col + w], old.log_odds)
    np.testing.assert_array_equal(g.counts[d_row:d_row + h, d_col:d_col + w], old.counts)
    # new cells are unknown
    assert g.log_odds.sum() == pytest.approx(old.log_odds.sum())
    assert int(g.counts.sum()) == int(old.counts.sum())


def test_growth_inside_is_a_no_op_and_the_limit_leaves_the_grid_alone():
    g = OccupancyGrid((10, 10))
    arr = g.log_odds
    assert g.grow_to_include(0, 10, 0, 10) == (0, 0)
    assert g.log_odds is arr
    with pytest.raises(ValueError, match="limit"):
        g.grow_to_include(-200, 5, 0, 5, block=64, max_cells=100)
    assert g.shape == (10, 10) and g.x0_cm == 0.0 and g.y0_cm == 0.0


def test_region_copies_are_clipped_and_independent():
    g = OccupancyGrid((20, 30))
    g.log_odds[:] = np.arange(600).reshape(20, 30)
    lo, co = g.region(-5, 3, 28, 40)
    assert lo.shape == (3, 2) and co.shape == (3, 2)
    np.testing.assert_array_equal(lo, g.log_odds[0:3, 28:30])
    lo[:] = -1
    assert g.log_odds[0, 28] == 28


@pytest.mark.parametrize("kwargs,match", [
    (dict(shape=(0, 5)), "shape"),
    (dict(cell_cm=0.0), "cell_cm"),
    (dict(cell_cm=float("nan")), "cell_cm"),
    (dict(x0_cm=float("inf")), "x0_cm"),
])
def test_bad_grid_parameters_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OccupancyGrid(**kwargs)
