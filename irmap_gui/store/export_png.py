"""PNG exports of a session's map: as shown (colour) or plain greyscale.

The colour picture is :func:`irmap_gui.core.render.render_map_rgb` (free near
white, unknown steel blue-grey, occupied near black; cells never observed
exactly unknown); the greyscale one :func:`~irmap_gui.core.render.render_map_gray`
(255 free, 128 unknown, 0 occupied). One pixel per cell, row 0 on top (the
largest y), so the picture is the right way up.
"""

from __future__ import annotations

from pathlib import Path

from irmap_gui.core.render import render_map_gray, render_map_rgb, save_png


def export_png(path, session, *, colormap: str = "irmap") -> Path:
    """The map as shown, one pixel per cell, atomically written."""
    return save_png(path, render_map_rgb(session.probability(), session.counts,
                                         colormap=colormap))


def export_png_gray(path, session) -> Path:
    """A plain greyscale map (255 free, 128 unknown, 0 occupied)."""
    return save_png(path, render_map_gray(session.probability()))
