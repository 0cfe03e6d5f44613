"""The published network of eq. 2 (irmap_gui.core.corrector)."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from irmap_gui.core.corrector import N_PARAMS, PAPER_CORRECTOR, Corrector, IdentityCorrector

# DESIGN.md §1: checked values of the published network, to 5 decimals.
PUBLISHED = [(0.10, 0.14114), (0.50, 0.45422), (1.00, 0.94756), (1.50, 1.37970),
             (2.00, 1.84617), (2.50, 2.41454), (3.00, 3.02957)]

# eq. 2 typed in again from the paper, as plain lists
W1 = [-5.7950, -6.2927, -2.9562, 2.4116, -4.3381, -5.4769]
B1 = [18.3913, 16.7640, 6.5854, -2.8336, 2.4960, -1.0804]
W2T = [[0.1691, 1.8179], [3.5284, 0.6239], [0.4716, -0.3999],
       [-0.1736, -2.5846], [0.0987, -0.1048], [0.6648, -1.6205]]
B2 = [-3.9994, -0.7220]
W3 = [-2.6751, -0.4954]
B3 = 0.1639


def brute_force(x: float) -> float:
    """Eq. 2 written out with scalar loops (an independent transcription)."""
    h1 = [math.tanh(W1[i] * x + B1[i]) for i in range(6)]
    h2 = [math.tanh(sum(W2T[i][k] * h1[i] for i in range(6)) + B2[k]) for k in range(2)]
    return W3[0] * h2[0] + W3[1] * h2[1] + B3


@pytest.mark.parametrize("reading_m,true_m", PUBLISHED)
def test_published_values(reading_m, true_m):
    assert PAPER_CORRECTOR(reading_m) == pytest.approx(true_m, abs=1e-5)
    assert brute_force(reading_m) == pytest.approx(true_m, abs=1e-5)


def test_vectorised_matches_brute_force_and_keeps_shape():
    x = np.linspace(0.05, 3.2, 24).reshape(4, 6)
    y = PAPER_CORRECTOR(x)
    assert y.shape == (4, 6)
    ref = np.array([[brute_force(v) for v in row] for row in x])
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-12)
    assert isinstance(PAPER_CORRECTOR(1.0), float)


def test_correct_cm_is_metres_scaled():
    cm = np.array([10.0, 150.0, 300.0])
    np.testing.assert_allclose(PAPER_CORRECTOR.correct_cm(cm),
                               [brute_force(v / 100) * 100 for v in cm], atol=1e-10)


def test_nan_passes_through():
    y = PAPER_CORRECTOR(np.array([1.0, np.nan]))
    assert np.isfinite(y[0]) and np.isnan(y[1])


def test_strictly_increasing_on_working_range():
    x = np.linspace(0.05, 3.2, 20001)
    assert np.all(np.diff(PAPER_CORRECTOR(x)) > 0)


@settings(max_examples=60, deadline=None)
@given(st.floats(min_value=0.06, max_value=3.19))
def test_inverse_round_trip(reading_m):
    true_m = PAPER_CORRECTOR(reading_m)
    assert PAPER_CORRECTOR.inverse_m(true_m) == pytest.approx(reading_m, abs=1e-9)


def test_inverse_vectorised_and_clipped():
    t = PAPER_CORRECTOR(np.array([0.2, 1.0, 2.9]))
    np.testing.assert_allclose(PAPER_CORRECTOR.inverse_m(t), [0.2, 1.0, 2.9], atol=1e-9)
    lo, hi = PAPER_CORRECTOR(0.05), PAPER_CORRECTOR(3.2)
    np.testing.assert_allclose(PAPER_CORRECTOR.inverse_m([lo - 1.0, hi + 1.0]), [0.05, 3.2])


def test_inverse_refuses_a_folding_network():
    v = PAPER_CORRECTOR.to_vector().copy()
    v[26] *= -1.0  # flip one output weight: the curve is no longer monotonic
    with pytest.raises(ValueError, match="not strictly increasing"):
        Corrector.from_vector(v).inverse_m(1.0)


def test_dict_round_trip_through_json():
    d = json.loads(json.dumps(PAPER_CORRECTOR.to_dict()))
    back = Corrector.from_dict(d)
    assert back == PAPER_CORRECTOR
    assert hash(back) == hash(PAPER_CORRECTOR)


def test_vector_round_trip_and_order():
    v = PAPER_CORRECTOR.to_vector()
    assert v.shape == (N_PARAMS,) == (29,)
    np.testing.assert_array_equal(v[:6], W1)
    assert v[-1] == B3
    assert Corrector.from_vector(v) == PAPER_CORRECTOR


def test_weights_are_read_only():
    with pytest.raises(ValueError):
        PAPER_CORRECTOR.W1[0] = 0.0


@pytest.mark.parametrize("name,bad", [
    ("W1", np.zeros(5)), ("b1", np.zeros((6, 1))), ("W2", np.zeros((6, 2))),
    ("b2", np.zeros(3)), ("W3", np.zeros(1)),
])
def test_bad_shapes_rejected(name, bad):
    d = PAPER_CORRECTOR.to_dict()
    d[name] = bad.tolist()
    with pytest.raises(ValueError, match=name):
        Corrector.from_dict(d)


def test_non_finite_and_missing_weights_rejected():
    d = PAPER_CORRECTOR.to_dict()
    d["b1"][2] = float("nan")
    with pytest.raises(ValueError, match="b1"):
        Corrector.from_dict(d)
    d = PAPER_CORRECTOR.to_dict()
    del d["W3"]
    with pytest.raises(ValueError, match="W3"):
        Corrector.from_dict(d)
    with pytest.raises(ValueError, match="29"):
        Corrector.from_vector(np.zeros(28))


def test_identity_corrector():
    ident = IdentityCorrector()
    assert ident(1.25) == 1.25
    np.testing.assert_array_equal(ident.correct_cm([10.0, np.nan]), [10.0, np.nan])
