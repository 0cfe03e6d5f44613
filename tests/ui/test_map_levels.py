"""Pooled levels of the map image: the pooling rule, and incremental updates."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from irmap_gui.ui import colormaps
from irmap_gui.ui.map_levels import UNKNOWN_INDEX, PooledImage, pool2


def pool2_brute(index, rule):
    """A transcription of the rule, block by block."""
    h, w = index.shape
    out = np.zeros(((h + 1) // 2, (w + 1) // 2), np.uint8)
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            block = [int(v) for v in index[2 * i:2 * i + 2, 2 * j:2 * j + 2].ravel()]
            if rule == "max":
                out[i, j] = max(block)
            else:
                occupied = [v for v in block if v > UNKNOWN_INDEX]
                out[i, j] = max(occupied) if occupied else min(block)
    return out


index_images = arrays(np.uint8, st.tuples(st.integers(1, 9), st.integers(1, 9)))


@settings(max_examples=60, deadline=None)
@given(index_images, st.sampled_from(["occupancy", "max"]))
def test_pool2_is_the_rule(index, rule):
    np.testing.assert_array_equal(pool2(index, rule), pool2_brute(index, rule))


def test_the_unknown_index_is_the_colour_maps():
    assert colormaps.probability_index(np.zeros((1, 1)))[0, 0] == UNKNOWN_INDEX
    assert colormaps.probability_index(np.array([[5.0]]), np.array([[0]]))[0, 0] == UNKNOWN_INDEX


def test_a_thin_wall_survives_every_level():
    idx = np.full((37, 53), 10, np.uint8)       # observed free
    idx[:, :5] = UNKNOWN_INDEX                  # unknown beside it
    idx[20, 7:50] = 240                         # a wall one cell thick
    img = PooledImage(idx, colormaps.PROBABILITY_PACKED)
    wall = colormaps.PROBABILITY_PACKED[240]
    free = colormaps.PROBABILITY_PACKED[10]
    for k in range(1, img.max_level() + 1):
        packed = img.packed(k)
        assert packed.shape == (-(-37 // 2 ** k), -(-53 // 2 ** k))
        assert np.any(packed == wall)           # the wall is still there
        if k <= 2:
            # observed free space is not eaten by the unknown next to it
            assert packed[0, -1] == free


@settings(max_examples=30, deadline=None)
@given(arrays(np.uint8, st.tuples(st.integers(2, 40), st.integers(2, 40))),
       st.lists(st.tuples(st.integers(0, 39), st.integers(1, 12), st.integers(0, 39),
                          st.integers(1, 12), st.integers(0, 255)), min_size=1, max_size=4),
       st.sampled_from(["occupancy", "max"]), st.integers(0, 6))
def test_region_updates_equal_a_fresh_pyramid(index, edits, rule, built):
    img = PooledImage(index.copy(), colormaps.PROBABILITY_PACKED, rule)
    img.packed(built)                                # some levels exist already
    current = index.copy()
    h, w = index.shape
    for r0, dh, c0, dw, value in edits:
        r0, c0 = min(r0, h - 1), min(c0, w - 1)
        r1, c1 = min(r0 + dh, h), min(c0 + dw, w)
        block = np.full((r1 - r0, c1 - c0), value, np.uint8)
        current[r0:r1, c0:c1] = block
        img.set_region((r0, r1, c0, c1), block)
    fresh = PooledImage(current, colormaps.PROBABILITY_PACKED, rule)
    for k in range(img.max_level() + 1):
        np.testing.assert_array_equal(img.packed(k), fresh.packed(k))


def test_bad_rule_is_refused():
    with pytest.raises(ValueError, match="unknown pooling rule 'mean'"):
        pool2(np.zeros((2, 2), np.uint8), "mean")


@settings(max_examples=40, deadline=None)
@given(arrays(np.uint8, st.tuples(st.integers(1, 30), st.integers(1, 30))),
       st.integers(0, 3), st.integers(0, 3), st.integers(0, 9), st.integers(0, 9),
       st.sampled_from(["occupancy", "max"]), st.integers(0, 5), st.integers(0, 2 ** 32 - 1))
def test_an_embedded_image_equals_a_fresh_pyramid(old, top_blocks, left_blocks, extra_rows,
                                                  extra_cols, rule, built, seed):
    """Growth by whole 4-cell blocks on top/left (levels 1-2 carried) and any amount
    on the bottom/right, with a few old cells changed on the way."""
    rng = np.random.default_rng(seed)
    d_row, d_col = 4 * top_blocks, 4 * left_blocks
    ph, pw = old.shape
    h, w = d_row + ph + extra_rows, d_col + pw + extra_cols
    new = rng.integers(0, 256, (h, w)).astype(np.uint8)
    new[d_row:d_row + ph, d_col:d_col + pw] = old
    changed = None
    if ph > 1 and pw > 1:
        new[d_row, d_col] = 255 - old[0, 0]
        changed = (d_row, d_row + 1, d_col, d_col + 1)
    img = PooledImage(old.copy(), colormaps.PROBABILITY_PACKED, rule)
    img.packed(built)
    margins = [(0, d_row, 0, w), (d_row + ph, h, 0, w),
               (d_row, d_row + ph, 0, d_col), (d_row, d_row + ph, d_col + pw, w)]
    regions = [m for m in margins + [changed] if m is not None and m[0] < m[1] and m[2] < m[3]]
    grown = img.embed((h, w), (d_row, d_col), regions,
                      lambda r0, r1, c0, c1: new[r0:r1, c0:c1])
    fresh = PooledImage(new, colormaps.PROBABILITY_PACKED, rule)
    for k in range(fresh.max_level() + 1):
        np.testing.assert_array_equal(grown.packed(k), fresh.packed(k))
