"""Colour maps of the map view: the numbers-to-colour step and the colour bars.

The probability colours are those of :mod:`irmap_gui.core.render` (the
``"irmap"`` CIELAB map: free near white, unknown steel blue-grey, occupied
near black), so the live view, exported PNGs and reports show one picture.
This module adds what the view needs on top of that:

- colouring straight from log-odds into a packed RGBA buffer, one region at a
  time (the view redraws only what changed);
- the evidence map of one scan (diverging about 0, untouched cells see-through);
- observation counts on a log scale;
- :class:`pyqtgraph.ColorMap` objects for the colour bars.

All colouring functions are plain numpy and never modify their input.
Packed colours are ``uint32`` views of RGBA bytes in memory order, so a
``(h, w)`` uint32 array viewed as ``(h, w, 4)`` uint8 is an RGBA image.
"""

from __future__ import annotations

import math

import numpy as np

from irmap_gui.core.render import colormap_lut
from irmap_gui.ui.pg_setup import pg

#: Size of every lookup table here (index = round(255 * normalised value)).
LUT_SIZE = 256

#: Log-odds beyond this are clipped before the logistic: p is 0 or 1 to
#: double precision there, and exp() would overflow further out.
_LOG_ODDS_CLIP = 40.0

#: The evidence of one scan spans orders of magnitude: a typical hit adds
#: +0.1 to +1.5 to a cell's log-odds, a beam passing close by the sensor
#: takes off tens. So its colour scale is an asinh scale: linear within
#: +-EVIDENCE_LINEAR, logarithmic beyond, saturated at +-EVIDENCE_LIMIT.
EVIDENCE_LINEAR = 0.1
EVIDENCE_LIMIT = 100.0

#: Colour of never-observed cells in the counts layer: neutral grey, no hue,
#: so it cannot be read as a count on the viridis scale.
COUNTS_UNSEEN_RGBA = (150, 150, 150, 255)


def _rgba(lut_rgb: np.ndarray, alpha: int = 255) -> np.ndarray:
    lut = np.empty((lut_rgb.shape[0], 4), dtype=np.uint8)
    lut[:, :3] = lut_rgb
    lut[:, 3] = alpha
    return lut


def pack(rgba) -> np.ndarray:
    """Pack (..., 4) uint8 RGBA into (...) uint32 with the same memory layout."""
    a = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8))
    return a.view(np.uint32).reshape(a.shape[:-1])


def unpack(packed: np.ndarray) -> np.ndarray:
    """(...) uint32 packed colours -> (..., 4) uint8 RGBA (a view when possible)."""
    p = np.ascontiguousarray(packed, dtype=np.uint32)
    return p.view(np.uint8).reshape(p.shape + (4,))


# -- probability (the global map) ---------------------------------------------

PROBABILITY_RGBA = _rgba(colormap_lut("irmap"))
PROBABILITY_RGBA.setflags(write=False)
PROBABILITY_PACKED = pack(PROBABILITY_RGBA)
PROBABILITY_PACKED.setflags(write=False)
_UNKNOWN_INDEX = int(np.rint(0.5 * (LUT_SIZE - 1)))

#: RGBA of unknown cells (p = 0.5 or never observed), as in core.render.
UNKNOWN_RGBA = tuple(int(v) for v in PROBABILITY_RGBA[_UNKNOWN_INDEX])


def probability_index(log_odds, counts=None) -> np.ndarray:
    """LUT index of each cell: round(255 p), p = 1 / (1 + exp(-L)).

    Parameters
    ----------
    log_odds : (h, w) array_like of float
        Log-odds of occupancy; NaN counts as unknown.
    counts : (h, w) array_like of int, optional
        Observations; never-observed cells get the unknown index whatever
        their log-odds (the rule of :func:`irmap_gui.core.render.render_map_rgb`).

    Returns
    -------
    (h, w) ndarray of uint8
    """
    # NaN -> L = 0 -> p = 0.5, the unknown index, as core.render maps NaN.
    # One scratch array, worked in place: a full 2001 x 2001 grid passes
    # through here when a map is rebuilt.
    t = np.array(log_odds, dtype=float)  # a copy: the input is never touched
    nan = np.isnan(t)
    if nan.any():
        t[nan] = 0.0
    np.clip(t, -_LOG_ODDS_CLIP, _LOG_ODDS_CLIP, out=t)  # also takes +-inf to +-40
    np.negative(t, out=t)
    np.exp(t, out=t)
    t += 1.0
    np.divide(1.0, t, out=t)         # p = 1 / (1 + exp(-L)), the same operations
    t *= LUT_SIZE - 1
    np.rint(t, out=t)
    idx = t.astype(np.uint8)
    if counts is not None:
        idx[np.asarray(counts) == 0] = _UNKNOWN_INDEX
    return idx


def probability_packed(log_odds, counts=None) -> np.ndarray:
    """(h, w) uint32 packed RGBA of a log-odds region (see :func:`probability_index`)."""
    return PROBABILITY_PACKED[probability_index(log_odds, counts)]


# -- observation counts --------------------------------------------------------

_COUNTS_CMAP_NAME = "viridis"


def counts_top_decades(max_count: int) -> int:
    """Top of the counts scale, in decades: the smallest k >= 1 with 10**k >= max.

    The scale only ever grows by whole decades, so a view can keep colouring
    small regions on a fixed scale and recolour everything only when a count
    passes the next power of ten.

    >>> counts_top_decades(0), counts_top_decades(10), counts_top_decades(11)
    (1, 1, 2)
    """
    k = 1
    while 10 ** k < max_count:
        k += 1
    return k


def _counts_lut() -> np.ndarray:
    # index 0 = never observed; 1..255 = the viridis scale, 1 to 10**top observations
    lut = np.empty((LUT_SIZE, 4), dtype=np.uint8)
    lut[0] = COUNTS_UNSEEN_RGBA
    lut[1:] = pg.colormap.get(_COUNTS_CMAP_NAME).getLookupTable(nPts=LUT_SIZE - 1, alpha=True)
    return lut


#: (256, 4) RGBA of the counts layer: [0] never observed, [1:] the log scale.
COUNTS_RGBA = _counts_lut()
COUNTS_RGBA.setflags(write=False)
COUNTS_PACKED = pack(COUNTS_RGBA)
COUNTS_PACKED.setflags(write=False)


def counts_index(counts, top_decades: int) -> np.ndarray:
    """(h, w) uint8 colour index of observation counts on a log scale.

    0 for a cell never observed; a count c >= 1 is
    ``1 + round(254 * log10(c) / top_decades)``, clipped at the top, so 1
    observation is index 1 and 10**top_decades index 255. Larger indices
    mean more observations (the map view pools blocks by their maximum).
    """
    c = np.asarray(counts)
    v = np.log10(np.maximum(c, 1).astype(float)) / float(top_decades)
    idx = 1 + np.clip(np.rint(v * (LUT_SIZE - 2)), 0, LUT_SIZE - 2).astype(np.uint8)
    idx[c == 0] = 0
    return idx


def counts_packed(counts, top_decades: int) -> np.ndarray:
    """(h, w) uint32 packed RGBA of observation counts (see :func:`counts_index`)."""
    return COUNTS_PACKED[counts_index(counts, top_decades)]


# -- evidence of one scan (the local map) -------------------------------------

_EVIDENCE_CMAP_NAME = "CET-D1"


def _evidence_lut() -> np.ndarray:
    lut = pg.colormap.get(_EVIDENCE_CMAP_NAME).getLookupTable(nPts=LUT_SIZE, alpha=True)
    return np.asarray(lut, dtype=np.uint8)


EVIDENCE_RGBA = _evidence_lut()
EVIDENCE_RGBA.setflags(write=False)
_EVIDENCE_PACKED = pack(EVIDENCE_RGBA)


def evidence_unit(evidence, linear: float = EVIDENCE_LINEAR, limit: float = EVIDENCE_LIMIT):
    """Position of evidence values on the colour scale, in [-1, 1].

    ``asinh(e / linear) / asinh(limit / linear)``, clipped: 0 maps to 0,
    +-limit to +-1, and equal ratios beyond ``linear`` to equal steps.

    >>> float(evidence_unit(0.0)), float(evidence_unit(100.0)), float(evidence_unit(-1e6))
    (0.0, 1.0, -1.0)
    """
    e = np.asarray(evidence, dtype=float)
    return np.clip(np.arcsinh(e / linear) / math.asinh(limit / linear), -1.0, 1.0)


#: Colour-bar ticks of the evidence scale: (position in [-1, 1], label).
EVIDENCE_TICKS = [(float(evidence_unit(v)), f"{v:+g}" if v else "0")
                  for v in (-100.0, -10.0, -1.0, -0.1, 0.0, 0.1, 1.0, 10.0, 100.0)]


def evidence_packed(local_log_odds) -> np.ndarray:
    """(h, w) uint32 packed RGBA of one scan's evidence (log-odds added).

    Negative evidence (the scan saw the cell empty) is blue, positive (a hit)
    red, on the asinh scale of :func:`evidence_unit`. Cells the scan did not
    touch (evidence exactly 0) and NaN are fully transparent.
    """
    e = np.asarray(local_log_odds, dtype=float)
    finite = np.isfinite(e)
    v = evidence_unit(np.where(finite, e, 0.0))
    idx = np.rint((v + 1.0) * 0.5 * (LUT_SIZE - 1)).astype(np.intp)
    out = _EVIDENCE_PACKED[idx]
    out[~finite | (e == 0.0)] = 0
    return out


# -- colour bars ---------------------------------------------------------------

def _colormap_from_lut(lut: np.ndarray, name: str) -> "pg.ColorMap":
    pos = np.linspace(0.0, 1.0, lut.shape[0])
    return pg.ColorMap(pos, np.asarray(lut[:, :4] if lut.shape[1] == 4 else lut), name=name)


def probability_colormap() -> "pg.ColorMap":
    """The ``"irmap"`` probability map as a :class:`pyqtgraph.ColorMap` over [0, 1]."""
    return _colormap_from_lut(PROBABILITY_RGBA, "irmap")


def counts_colormap() -> "pg.ColorMap":
    """The counts map (viridis) over [0, 1] = [1, 10**top] observations."""
    return _colormap_from_lut(COUNTS_RGBA[1:], _COUNTS_CMAP_NAME)


def evidence_colormap() -> "pg.ColorMap":
    """The evidence map (CET-D1, blue-white-red) over [-1, 1] (see :func:`evidence_unit`)."""
    return _colormap_from_lut(EVIDENCE_RGBA, _EVIDENCE_CMAP_NAME)
