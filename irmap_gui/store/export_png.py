"""PNG exports of a session's map: as shown (colour) or plain greyscale.

The colour picture is :func:`irmap_gui.core.render.render_map_rgb` (free near
white, unknown steel blue-grey, occupied near black; cells never observed
exactly unknown); the greyscale one :func:`~irmap_gui.core.render.render_map_gray`
(255 free, 128 unknown, 0 occupied). One pixel per cell by default (or a
square of k pixels), row 0 on top (the largest y), so the picture is the
right way up.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from irmap_gui.core.render import render_map_gray, render_map_rgb, save_png

#: Largest picture side written (pixels): a 351-cell map at 20 px per cell is 7020.
MAX_SIDE_PX = 20000


def upscale(image: np.ndarray, pixels_per_cell: int) -> np.ndarray:
    """Each cell as a ``pixels_per_cell`` square (nearest neighbour, no blur)."""
    k = int(pixels_per_cell)
    if k < 1:
        raise ValueError(f"pixels per cell must be >= 1, got {pixels_per_cell}")
    if max(image.shape[:2]) * k > MAX_SIDE_PX:
        raise ValueError(f"{k} pixels per cell would make a picture wider than "
                         f"{MAX_SIDE_PX} pixels")
    if k == 1:
        return image
    return np.repeat(np.repeat(image, k, axis=0), k, axis=1)


def export_png(path, session, *, colormap: str = "irmap", pixels_per_cell: int = 1) -> Path:
    """The map as shown, ``pixels_per_cell`` pixels per cell side, atomically written."""
    rgb = render_map_rgb(session.probability(), session.counts, colormap=colormap)
    return save_png(path, upscale(rgb, pixels_per_cell))


def export_png_gray(path, session, *, pixels_per_cell: int = 1) -> Path:
    """A plain greyscale map (255 free, 128 unknown, 0 occupied)."""
    return save_png(path, upscale(render_map_gray(session.probability()), pixels_per_cell))
