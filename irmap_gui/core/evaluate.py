"""Scoring an occupancy map against ground truth (definitions in docs/evaluation.md).

All inputs are arrays on one grid, in the same (row, col) layout; nothing here
knows where the grid lies in the world. A cell is *classed occupied* when
``p >= 0.65`` and *classed free* when ``p <= 0.35``; cells between are
unknown.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

#: A cell is classed occupied at or above this probability.
P_OCCUPIED = 0.65
#: A cell is classed free at or below this probability.
P_FREE = 0.35


def _ratio(num: int, den: int) -> float:
    # An empty denominator scores 0 rather than NaN so the result stays valid
    # JSON; the counts in the result tell the two cases apart.
    return float(num) / float(den) if den else 0.0


def dilate(mask: np.ndarray, cells: int) -> np.ndarray:
    """Cells within Chebyshev distance ``cells`` of a set cell (8-neighbourhood for 1).

    >>> m = np.zeros((3, 4), bool); m[0, 0] = True
    >>> dilate(m, 1).astype(int)
    array([[1, 1, 0, 0],
           [1, 1, 0, 0],
           [0, 0, 0, 0]])
    """
    if cells <= 0:
        return mask.copy()
    structure = np.ones((2 * cells + 1, 2 * cells + 1), dtype=bool)
    return ndimage.binary_dilation(mask, structure=structure)


def evaluate_map(prob, truth_occupied, observable, free_truth=None, known=None,
                 tolerance_cells: int = 1, p_occupied: float = P_OCCUPIED,
                 p_free: float = P_FREE) -> dict:
    """Score a probability map against the ground truth.

    Parameters
    ----------
    prob : (H, W) array_like of float
        p(occupied) per cell.
    truth_occupied : (H, W) array_like of bool
        Cells the world's surfaces occupy.
    observable : (H, W) array_like of bool
        True occupied cells that a noise-free scan from the run's poses hits;
        recall is counted over these.
    free_truth : (H, W) array_like of bool, optional
        Cells that are truly free. Default: every cell not in ``truth_occupied``.
    known : (H, W) array_like of bool, optional
        The area the run explores (cells a noise-free beam crosses or hits);
        coverage is counted over it. Default: the whole grid.
    tolerance_cells : int
        A classed-occupied cell is correct when a true occupied cell lies
        within this many cells (Chebyshev distance; 1 = the 8-neighbourhood);
        an observable cell is recalled when a classed-occupied cell does.
    p_occupied, p_free : float
        Classification thresholds.

    Returns
    -------
    dict
        ``precision``, ``recall``, ``f1``, ``free_accuracy``, ``coverage``
        (floats in [0, 1]; 0 when their denominator is empty),
        ``surface_free_rate`` (observable cells classed free, without
        tolerance: holes in walls and obstacles; lower is better) and the
        counts behind them: ``n_classed_occupied``, ``n_correct_occupied``,
        ``n_observable_free``,
        ``n_classed_free``, ``n_correct_free``, ``n_true_occupied``,
        ``n_observable``, ``n_recalled``, ``n_known``, ``n_known_classed``,
        plus ``tolerance_cells``, ``p_occupied``, ``p_free``.
    """
    p = np.asarray(prob, dtype=float)
    if p.ndim != 2:
        raise ValueError(f"prob must be a 2-D grid, got shape {p.shape}")
    truth = np.asarray(truth_occupied, dtype=bool)
    obs = np.asarray(observable, dtype=bool)
    masks = {"truth_occupied": truth, "observable": obs}
    if free_truth is not None:
        masks["free_truth"] = np.asarray(free_truth, dtype=bool)
    if known is not None:
        masks["known"] = np.asarray(known, dtype=bool)
    for name, m in masks.items():
        if m.shape != p.shape:
            raise ValueError(f"{name} has shape {m.shape}, the map {p.shape}: they must be on the same grid")
    if isinstance(tolerance_cells, bool) or int(tolerance_cells) != tolerance_cells or tolerance_cells < 0:
        raise ValueError(f"tolerance_cells must be a non-negative integer, got {tolerance_cells!r}")
    tolerance_cells = int(tolerance_cells)
    if not (0.0 <= p_free < p_occupied <= 1.0):
        raise ValueError(f"thresholds must satisfy 0 <= p_free < p_occupied <= 1, got {p_free}, {p_occupied}")
    free_t = masks.get("free_truth", ~truth)
    known_m = masks.get("known", np.ones(p.shape, dtype=bool))

    finite = np.isfinite(p)
    occ = finite & (p >= p_occupied)
    free = finite & (p <= p_free)

    near_truth = dilate(truth, tolerance_cells)
    near_occ = dilate(occ, tolerance_cells)
    n_occ = int(occ.sum())
    n_correct_occ = int((occ & near_truth).sum())
    n_obs = int(obs.sum())
    n_recalled = int((obs & near_occ).sum())
    n_free = int(free.sum())
    n_correct_free = int((free & free_t).sum())
    n_observable_free = int((obs & free).sum())
    n_known = int(known_m.sum())
    n_known_classed = int((known_m & (occ | free)).sum())

    precision = _ratio(n_correct_occ, n_occ)
    recall = _ratio(n_recalled, n_obs)
    f1 = 2.0 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "free_accuracy": _ratio(n_correct_free, n_free),
        "coverage": _ratio(n_known_classed, n_known),
        "surface_free_rate": _ratio(n_observable_free, n_obs),
        "n_observable_free": n_observable_free,
        "n_classed_occupied": n_occ,
        "n_correct_occupied": n_correct_occ,
        "n_classed_free": n_free,
        "n_correct_free": n_correct_free,
        "n_true_occupied": int(truth.sum()),
        "n_observable": n_obs,
        "n_recalled": n_recalled,
        "n_known": n_known,
        "n_known_classed": n_known_classed,
        "tolerance_cells": tolerance_cells,
        "p_occupied": float(p_occupied),
        "p_free": float(p_free),
    }


#: Colours of :func:`error_map_rgb` (RGB).
ERROR_COLOURS = {
    "unknown": (150, 150, 150),
    "free_correct": (255, 255, 255),
    "free_wrong": (255, 150, 0),
    "occupied_correct": (20, 20, 20),
    "occupied_wrong": (220, 30, 30),
    "missed": (40, 110, 255),
}


def error_map_rgb(prob, truth_occupied, observable, free_truth=None, tolerance_cells: int = 1,
                  p_occupied: float = P_OCCUPIED, p_free: float = P_FREE) -> np.ndarray:
    """A picture of where a map is right and wrong, by the measures of :func:`evaluate_map`.

    Colours (:data:`ERROR_COLOURS`): classed-occupied cells near the truth
    black, far from it red; observable cells without a classed-occupied cell
    near them blue; classed-free cells truly free white, not truly free
    orange; everything else grey.

    Returns
    -------
    (H, W, 3) ndarray of uint8
        Row 0 on top, as the grid.
    """
    p = np.asarray(prob, dtype=float)
    truth = np.asarray(truth_occupied, dtype=bool)
    obs = np.asarray(observable, dtype=bool)
    free_t = ~truth if free_truth is None else np.asarray(free_truth, dtype=bool)
    finite = np.isfinite(p)
    occ = finite & (p >= p_occupied)
    free = finite & (p <= p_free)
    near_truth = dilate(truth, tolerance_cells)
    missed = obs & ~dilate(occ, tolerance_cells)
    rgb = np.empty(p.shape + (3,), dtype=np.uint8)
    rgb[:] = ERROR_COLOURS["unknown"]
    rgb[free & free_t] = ERROR_COLOURS["free_correct"]
    rgb[free & ~free_t] = ERROR_COLOURS["free_wrong"]
    rgb[missed] = ERROR_COLOURS["missed"]
    rgb[occ & near_truth] = ERROR_COLOURS["occupied_correct"]
    rgb[occ & ~near_truth] = ERROR_COLOURS["occupied_wrong"]
    return rgb
