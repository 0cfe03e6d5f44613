"""The view's colouring against core.render and against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from irmap_gui.core.render import render_map_rgb, unknown_rgb
from irmap_gui.ui import colormaps


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 12), st.integers(1, 12)),
              elements=st.floats(-60.0, 60.0)),
       st.integers(0, 2 ** 32 - 1))
def test_probability_colours_are_core_render_colours(log_odds, seed):
    counts = np.random.default_rng(seed).integers(0, 3, log_odds.shape).astype(np.uint32)
    prob = 1.0 / (1.0 + np.exp(-log_odds))
    rgba = colormaps.unpack(colormaps.probability_packed(log_odds, counts))
    np.testing.assert_array_equal(rgba[..., :3], render_map_rgb(prob, counts))
    assert np.all(rgba[..., 3] == 255)


def test_extreme_and_missing_log_odds():
    L = np.array([[np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0]])
    rgba = colormaps.unpack(colormaps.probability_packed(L))
    unknown = unknown_rgb()
    assert tuple(rgba[0, 0, :3]) == unknown and tuple(rgba[0, 5, :3]) == unknown
    occupied = tuple(render_map_rgb(np.array([[1.0]]))[0, 0])
    free = tuple(render_map_rgb(np.array([[0.0]]))[0, 0])
    assert tuple(rgba[0, 1, :3]) == occupied and tuple(rgba[0, 3, :3]) == occupied
    assert tuple(rgba[0, 2, :3]) == free and tuple(rgba[0, 4, :3]) == free
    assert colormaps.UNKNOWN_RGBA[:3] == unknown


def test_pack_and_unpack_are_inverse():
    rgba = np.random.default_rng(1).integers(0, 256, (5, 7, 4)).astype(np.uint8)
    np.testing.assert_array_equal(colormaps.unpack(colormaps.pack(rgba)), rgba)


@pytest.mark.parametrize("max_count, top", [(0, 1), (1, 1), (10, 1), (11, 2), (100, 2), (101, 3),
                                            (10 ** 6, 6)])
def test_counts_scale_grows_by_decades(max_count, top):
    assert colormaps.counts_top_decades(max_count) == top


def test_counts_colours_are_log_spaced():
    c = np.array([[0, 1, 10, 100, 1000, 5000]], dtype=np.uint32)
    rgba = colormaps.unpack(colormaps.counts_packed(c, 3))
    assert tuple(rgba[0, 0]) == colormaps.COUNTS_UNSEEN_RGBA
    lut = colormaps.COUNTS_RGBA
    # 1, 10, 100, 1000 at 0, 1/3, 2/3, 1 of the scale; beyond the top: clipped
    for j, frac in zip(range(1, 6), (0.0, 1 / 3, 2 / 3, 1.0, 1.0)):
        np.testing.assert_array_equal(rgba[0, j], lut[1 + int(round(frac * 254))])
    # more observations, larger index (pooling by maximum relies on it)
    assert np.all(np.diff(colormaps.counts_index(c, 3)[0].astype(int)) >= 0)


def test_evidence_scale_is_asinh_and_symmetric():
    for e in (0.05, 0.1, 1.0, 10.0, 99.0):
        u = float(colormaps.evidence_unit(e))
        assert u == pytest.approx(math.asinh(e / 0.1) / math.asinh(1000.0), rel=1e-12)
        assert float(colormaps.evidence_unit(-e)) == pytest.approx(-u)
    assert float(colormaps.evidence_unit(1e9)) == 1.0
    rgba = colormaps.unpack(colormaps.evidence_packed(np.array([[0.0, np.nan, 0.5, -0.5, 50.0]])))
    assert rgba[0, 0, 3] == 0 and rgba[0, 1, 3] == 0         # untouched / missing: see-through
    red_small, blue_small, red_big = rgba[0, 2], rgba[0, 3], rgba[0, 4]
    assert red_small[0] > red_small[2] and blue_small[2] > blue_small[0]
    # a stronger hit is a more saturated red (further from the white centre)
    assert int(red_big[1]) < int(red_small[1])
    labels = [t[1] for t in colormaps.EVIDENCE_TICKS]
    assert labels == ["-100", "-10", "-1", "-0.1", "0", "+0.1", "+1", "+10", "+100"]
