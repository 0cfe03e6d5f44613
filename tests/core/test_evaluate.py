"""Map scores on small hand-made grids whose answers are worked out by hand."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from irmap_gui.core.evaluate import dilate, evaluate_map


def _hand_grid():
    # 5x5 grid. A wall at (1,1) (1,2) (1,3) and a post at (4,0).
    truth = np.zeros((5, 5), bool)
    truth[1, 1:4] = True
    truth[4, 0] = True
    # the run saw (1,1), (1,2) and the post, not (1,3)
    observable = np.zeros((5, 5), bool)
    observable[1, 1] = observable[1, 2] = observable[4, 0] = True
    prob = np.full((5, 5), 0.5)
    prob[1, 1] = 0.9    # occupied, on the wall: correct
    prob[2, 2] = 0.65   # occupied (threshold is inclusive), next to the wall: correct within 1 cell
    prob[4, 4] = 0.8    # occupied, 3 cells from anything true: wrong
    prob[3, 0] = 0.1    # free, truly free
    prob[1, 3] = 0.2    # free, but a wall cell: wrong
    prob[0, 0] = 0.35   # free (inclusive), truly free
    prob[0, 4] = 0.36   # unknown
    return prob, truth, observable


def test_hand_worked_scores():
    prob, truth, observable = _hand_grid()
    known = np.zeros((5, 5), bool)
    known[0:3, :] = True  # rows 0-2: 15 cells
    r = evaluate_map(prob, truth, observable, known=known)
    # classed occupied: (1,1) (2,2) (4,4); within one cell of the truth: (1,1) (2,2)
    assert r["n_classed_occupied"] == 3 and r["n_correct_occupied"] == 2
    assert r["precision"] == pytest.approx(2 / 3)
    # observable (1,1) (1,2) have a classed-occupied cell within one cell; the post (4,0) has none
    # ((2,2) is two cells away from it)
    assert r["n_observable"] == 3 and r["n_recalled"] == 2
    assert r["recall"] == pytest.approx(2 / 3)
    assert r["f1"] == pytest.approx(2 * (2 / 3) * (2 / 3) / (4 / 3))
    # classed free: (3,0) (1,3) (0,0); (1,3) is a wall cell
    assert r["n_classed_free"] == 3 and r["n_correct_free"] == 2
    assert r["free_accuracy"] == pytest.approx(2 / 3)
    # known rows 0-2 hold the classed cells (0,0) (1,1) (1,3) (2,2): 4 of 15
    assert r["n_known"] == 15 and r["n_known_classed"] == 4
    assert r["coverage"] == pytest.approx(4 / 15)
    assert r["n_true_occupied"] == 4


def test_zero_tolerance_is_exact_cell_match():
    prob, truth, observable = _hand_grid()
    r = evaluate_map(prob, truth, observable, tolerance_cells=0)
    assert r["precision"] == pytest.approx(1 / 3)  # only (1,1) lies on a true cell
    assert r["recall"] == pytest.approx(1 / 3)  # only (1,1) is itself classed occupied
    # the whole grid is the known area by default: 6 classed cells of 25
    assert r["coverage"] == pytest.approx(6 / 25)


def test_free_truth_restricts_what_counts_as_free():
    prob, truth, observable = _hand_grid()
    free_truth = ~truth
    free_truth[0, :] = False  # e.g. row 0 lies outside the building
    r = evaluate_map(prob, truth, observable, free_truth=free_truth)
    assert r["n_correct_free"] == 1  # only (3,0) now; (0,0) is not truly free
    assert r["free_accuracy"] == pytest.approx(1 / 3)


def test_empty_denominators_score_zero_and_nan_is_unknown():
    truth = np.zeros((3, 3), bool)
    r = evaluate_map(np.full((3, 3), np.nan), truth, truth)
    assert r["precision"] == r["recall"] == r["f1"] == r["free_accuracy"] == r["coverage"] == 0.0
    assert r["n_classed_occupied"] == r["n_classed_free"] == 0


def test_perfect_map_scores_one():
    truth = np.zeros((6, 7), bool)
    truth[2, 1:6] = True
    prob = np.where(truth, 0.99, 0.01)
    r = evaluate_map(prob, truth, truth)
    assert r["precision"] == r["recall"] == r["f1"] == r["free_accuracy"] == r["coverage"] == 1.0


def test_bad_inputs_are_named():
    truth = np.zeros((3, 3), bool)
    with pytest.raises(ValueError, match="observable"):
        evaluate_map(np.zeros((3, 3)), truth, np.zeros((3, 4), bool))
    with pytest.raises(ValueError, match="tolerance_cells"):
        evaluate_map(np.zeros((3, 3)), truth, truth, tolerance_cells=-1)
    with pytest.raises(ValueError, match="2-D"):
        evaluate_map(np.zeros(3), truth, truth)


def _brute_force(prob, truth, obs, tol):
    """Loop transcription of the definitions in docs/evaluation.md."""
    H, W = prob.shape

    def near(mask, i, j):
        return any(mask[a, b] for a in range(max(0, i - tol), min(H, i + tol + 1))
                   for b in range(max(0, j - tol), min(W, j + tol + 1)))

    occ = prob >= 0.65
    free = prob <= 0.35
    tp = sum(1 for i in range(H) for j in range(W) if occ[i, j] and near(truth, i, j))
    rec = sum(1 for i in range(H) for j in range(W) if obs[i, j] and near(occ, i, j))
    fc = sum(1 for i in range(H) for j in range(W) if free[i, j] and not truth[i, j])
    return tp, rec, fc


@settings(max_examples=40, deadline=None)
@given(
    hnp.arrays(np.float64, (7, 9), elements=st.sampled_from([0.0, 0.2, 0.35, 0.5, 0.64, 0.65, 0.9])),
    hnp.arrays(np.bool_, (7, 9)),
    hnp.arrays(np.bool_, (7, 9)),
    st.integers(0, 2),
)
def test_matches_brute_force(prob, truth, obs_raw, tol):
    obs = obs_raw & truth
    r = evaluate_map(prob, truth, obs, tolerance_cells=tol)
    tp, rec, fc = _brute_force(prob, truth, obs, tol)
    assert r["n_correct_occupied"] == tp
    assert r["n_recalled"] == rec
    assert r["n_correct_free"] == fc


def test_dilate_is_chebyshev():
    m = np.zeros((7, 7), bool)
    m[3, 3] = True
    d = dilate(m, 2)
    ii, jj = np.nonzero(d)
    assert d.sum() == 25 and ii.min() == 1 and ii.max() == 5 and jj.min() == 1 and jj.max() == 5
    assert not m[0, 0]  # input not mutated
    assert dilate(m, 0).sum() == 1


def test_error_map_colours_follow_the_hand_worked_classes():
    from irmap_gui.core.evaluate import ERROR_COLOURS, error_map_rgb

    prob, truth, observable = _hand_grid()
    rgb = error_map_rgb(prob, truth, observable)
    assert rgb.shape == (5, 5, 3) and rgb.dtype == np.uint8

    def colour(i, j):
        return next(k for k, v in ERROR_COLOURS.items() if tuple(rgb[i, j]) == v)

    assert colour(1, 1) == colour(2, 2) == "occupied_correct"
    assert colour(4, 4) == "occupied_wrong"
    assert colour(4, 0) == "missed"  # the post no classed-occupied cell is near
    assert colour(3, 0) == colour(0, 0) == "free_correct"
    assert colour(1, 3) == "free_wrong"
    assert colour(0, 4) == "unknown"


def test_surface_free_rate_counts_holes_in_observed_surfaces():
    truth = np.zeros((4, 6), bool)
    truth[1, :] = True  # a wall along row 1, all of it observed
    prob = np.full((4, 6), 0.5)
    prob[1, 0:4] = 0.9
    prob[1, 4] = 0.2  # a hole in the wall ...
    prob[1, 5] = 0.35  # ... and another (the free threshold is inclusive)
    r = evaluate_map(prob, truth, truth)
    assert r["n_observable_free"] == 2 and r["surface_free_rate"] == pytest.approx(2 / 6)
    # the one-cell tolerance hides both holes from recall: (1,4) neighbours (1,3); (1,5) does not
    assert r["n_recalled"] == 5
