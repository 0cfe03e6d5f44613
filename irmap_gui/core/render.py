"""Occupancy grids as pictures: a perceptual colour map, a greyscale map, PNG files.

Row 0 of our grids is the top of the map (the largest y), so an image of the
array is already the right way up: no flip is needed anywhere in this module.

The ``"irmap"`` colour map runs from free (near white) through unknown (a
steel blue-grey, p = 0.5) to occupied (near black). Its lightness falls
monotonically with p(occupied), so it reads correctly in greyscale prints and
for colour-blind readers, while the blue hue that peaks at p = 0.5 sets
unknown space apart from both free and occupied cells at a glance. The map is
defined by control points in CIELAB (below, as data) and interpolated there,
so equal steps in p give even steps in perceived colour; no plotting library
is needed at run time.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from irmap_gui.atomic import atomic_write_bytes

#: Control points of the ``"irmap"`` colour map: (p_occupied, L*, a*, b*), D65.
#: L* falls monotonically (98 -> 12); chroma peaks at p = 0.5 (blue, b* < 0).
IRMAP_LAB_CONTROL_POINTS: tuple[tuple[float, float, float, float], ...] = (
    (0.00, 98.0, 0.0, 3.0),     # certainly free: warm paper white
    (0.25, 85.0, -1.5, -5.0),   # probably free: very light blue-grey
    (0.50, 64.0, -4.0, -22.0),  # unknown: steel blue-grey
    (0.75, 38.0, -1.0, -12.0),  # probably occupied: dark slate
    (1.00, 12.0, 0.0, -2.0),    # certainly occupied: near black
)

#: Grey level of the plain greyscale map for unknown cells (p = 0.5).
GRAY_UNKNOWN = 128

_LUT_SIZE = 256


def _lab_to_srgb8(lab: np.ndarray) -> np.ndarray:
    """(N, 3) CIELAB (D65) -> (N, 3) uint8 sRGB, clipped to the gamut."""
    L, a, b = lab[:, 0], lab[:, 1], lab[:, 2]
    fy = (L + 16.0) / 116.0
    fx = fy + a / 500.0
    fz = fy - b / 200.0
    eps = 6.0 / 29.0

    def finv(t):
        return np.where(t > eps, t ** 3, 3 * eps * eps * (t - 4.0 / 29.0))

    white = np.array([0.95047, 1.0, 1.08883])
    xyz = np.stack([finv(fx), finv(fy), finv(fz)], axis=1) * white
    m = np.array([[3.2404542, -1.5371385, -0.4985314],
                  [-0.9692660, 1.8760108, 0.0415560],
                  [0.0556434, -0.2040259, 1.0572252]])
    rgb_lin = np.clip(xyz @ m.T, 0.0, 1.0)
    rgb = np.where(rgb_lin <= 0.0031308, 12.92 * rgb_lin,
                   1.055 * np.power(rgb_lin, 1.0 / 2.4) - 0.055)
    return np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)


def _build_lut(points) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    p = np.linspace(0.0, 1.0, _LUT_SIZE)
    lab = np.stack([np.interp(p, pts[:, 0], pts[:, k]) for k in (1, 2, 3)], axis=1)
    lut = _lab_to_srgb8(lab)
    lut.setflags(write=False)
    return lut


#: name -> (256, 3) uint8 lookup table indexed by round(p * 255).
COLORMAPS: dict[str, np.ndarray] = {
    "irmap": _build_lut(IRMAP_LAB_CONTROL_POINTS),
    # plain grey: white free, black occupied (the same ramp as render_map_gray)
    "gray": np.repeat((255 - np.arange(_LUT_SIZE, dtype=np.uint8))[:, None], 3, axis=1),
}
COLORMAPS["gray"].setflags(write=False)


def colormap_lut(name: str = "irmap") -> np.ndarray:
    """The (256, 3) uint8 lookup table of a colour map, indexed by round(255 p).

    Raises
    ------
    ValueError
        For an unknown colour map name.
    """
    try:
        return COLORMAPS[name]
    except KeyError:
        raise ValueError(
            f"unknown colour map {name!r}; known: {', '.join(sorted(COLORMAPS))}"
        ) from None


def unknown_rgb(colormap: str = "irmap") -> tuple[int, int, int]:
    """The colour that marks unknown cells (p = 0.5, or never observed)."""
    lut = colormap_lut(colormap)
    return tuple(int(v) for v in lut[_index_of(np.array([0.5]))[0]])


def _check_prob(prob) -> np.ndarray:
    p = np.asarray(prob, dtype=float)
    if p.ndim != 2:
        raise ValueError(f"a probability map must be 2-D (H, W), got shape {p.shape}")
    return p


def _index_of(p: np.ndarray) -> np.ndarray:
    """LUT index round(255 p), NaN -> the index of p = 0.5, clipped to [0, 255]."""
    q = np.where(np.isfinite(p), p, 0.5)
    return np.clip(np.rint(q * (_LUT_SIZE - 1)), 0, _LUT_SIZE - 1).astype(np.intp)


def render_map_rgb(prob, counts=None, *, colormap: str = "irmap") -> np.ndarray:
    """Colour picture of an occupancy grid.

    Parameters
    ----------
    prob : (H, W) array_like of float
        p(occupied) per cell, row 0 on top (largest y). NaN counts as unknown.
    counts : (H, W) array_like of int, optional
        Observations per cell; cells never observed are drawn exactly in the
        unknown colour whatever their probability.
    colormap : str
        ``"irmap"`` (default) or ``"gray"``.

    Returns
    -------
    (H, W, 3) ndarray of uint8
        sRGB picture, row 0 on top; the input is not modified.
    """
    p = _check_prob(prob)
    lut = colormap_lut(colormap)
    idx = _index_of(p)
    if counts is not None:
        c = np.asarray(counts)
        if c.shape != p.shape:
            raise ValueError(f"counts shape {c.shape} does not match the map's {p.shape}")
        idx = np.where(c == 0, _index_of(np.array(0.5)), idx)
    return lut[idx]


def render_map_gray(prob) -> np.ndarray:
    """Plain greyscale picture: 255 free, 0 occupied, 128 unknown.

    Parameters
    ----------
    prob : (H, W) array_like of float
        p(occupied), row 0 on top; NaN counts as unknown.

    Returns
    -------
    (H, W) ndarray of uint8
        ``round(255 (1 - p))``, with p = 0.5 and NaN at :data:`GRAY_UNKNOWN`.
    """
    p = _check_prob(prob)
    q = np.where(np.isfinite(p), np.clip(p, 0.0, 1.0), 0.5)
    g = np.rint((1.0 - q) * 255.0)
    # round-half-to-even would give 128 for exactly 0.5 anyway; make it explicit
    g = np.where(q == 0.5, GRAY_UNKNOWN, g)
    return g.astype(np.uint8)


def encode_png(image) -> bytes:
    """PNG bytes of an (H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA uint8 image."""
    from PIL import Image  # Pillow is imported only when a file is written

    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise ValueError(f"a PNG image must be uint8, got {a.dtype}")
    if a.ndim == 2:
        mode = "L"
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        mode = "RGB" if a.shape[2] == 3 else "RGBA"
    else:
        raise ValueError(f"a PNG image must be (H, W), (H, W, 3) or (H, W, 4), got {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"cannot write an empty image of shape {a.shape}")
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(a), mode=mode).save(buf, format="PNG")
    return buf.getvalue()


def save_png(path, image) -> Path:
    """Write an image as PNG, atomically (a reader sees the old file or the new one).

    Parameters
    ----------
    path : str or Path
        Target file.
    image : (H, W) or (H, W, 3) or (H, W, 4) ndarray of uint8
        As from :func:`render_map_gray` or :func:`render_map_rgb`, row 0 on top.

    Returns
    -------
    Path
        The path written.
    """
    return atomic_write_bytes(path, encode_png(image))
