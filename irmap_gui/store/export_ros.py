"""Export a map for ROS ``map_server`` / nav2: a YAML file and its image.

The YAML follows the map_server format::

    image: map.pgm
    mode: trinary
    resolution: 0.05            # metres per cell
    origin: [-0.025, -17.525, 0.0]   # x, y, yaw: the lower-left corner of the lower-left cell
    negate: 0
    occupied_thresh: 0.65
    free_thresh: 0.196

ROS reads a pixel of value v as ``occ = (255 - v) / 255`` (``negate: 0``);
occupied when ``occ > occupied_thresh``, free when ``occ < free_thresh``,
unknown otherwise. Image row 0 is the top of the map (largest y), which is
also our grid's row 0, so no flip is needed.

Modes:

* ``trinary`` (default): a PGM (P5) with occupied 0 (p >= 0.65), free 254
  (p <= 0.35) and unknown 205 otherwise, the classes of ``irmap evaluate``.
  ``free_thresh`` is 0.196 as ROS map_saver writes it: 205 reads back as
  occ = 0.196 08, just above it, hence unknown (with 0.25 it would be free).
* ``scale``: a PNG in grey + alpha: the grey level is ``round(255 (1 - p))``
  for every observed cell, and alpha 0 marks the unknown ones, as nav2's
  map_saver does in scale mode; nav2 loads the in-between grey levels as
  graded occupancy values.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from irmap_gui.store.atomic import atomic_write_bytes, atomic_write_text

#: Occupancy classes of ``irmap evaluate`` (p(occupied) thresholds).
P_OCCUPIED = 0.65
P_FREE = 0.35

#: Pixel values of a trinary map (ROS map_saver's).
PIXEL_OCCUPIED = 0
PIXEL_FREE = 254
PIXEL_UNKNOWN = 205

#: Thresholds written to the YAML (ROS map_saver's defaults).
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196

MODES = ("trinary", "scale")


def ros_origin_m(shape, cell_cm: float, x0_cm: float, y0_cm: float) -> tuple[float, float, float]:
    """``origin`` of the map in metres: the lower-left corner of the lower-left cell.

    Parameters
    ----------
    shape : (H, W)
    cell_cm, x0_cm, y0_cm : float
        Grid frame: cell (0, 0) is centred at (x0, y0) and row i at y0 - i cell.

    Returns
    -------
    (x_m, y_m, yaw_rad)
    """
    h = int(shape[0])
    x = (x0_cm - cell_cm / 2.0) / 100.0
    y = (y0_cm - (h - 1) * cell_cm - cell_cm / 2.0) / 100.0
    return (x, y, 0.0)


def trinary_image(prob, counts=None) -> np.ndarray:
    """(H, W) uint8 trinary map: 0 occupied, 254 free, 205 unknown.

    Parameters
    ----------
    prob : (H, W) array_like of float
        p(occupied), row 0 on top.
    counts : (H, W) array_like, optional
        Cells never observed are unknown whatever their probability.
    """
    p = np.asarray(prob, dtype=float)
    img = np.full(p.shape, PIXEL_UNKNOWN, np.uint8)
    img[p <= P_FREE] = PIXEL_FREE
    img[p >= P_OCCUPIED] = PIXEL_OCCUPIED
    if counts is not None:
        img[np.asarray(counts) == 0] = PIXEL_UNKNOWN
    return img


def scale_image(prob, counts=None) -> np.ndarray:
    """(H, W, 2) uint8 grey + alpha: grey ``round(255 (1 - p))``, alpha 0 = unknown.

    Unknown means never observed (``counts == 0``), or, without counts,
    p exactly 0.5 (a cell no reading changed).
    """
    p = np.asarray(prob, dtype=float)
    grey = np.rint((1.0 - np.clip(np.nan_to_num(p, nan=0.5), 0.0, 1.0)) * 255.0).astype(np.uint8)
    unknown = ~np.isfinite(p) | (p == 0.5)
    if counts is not None:
        unknown = np.asarray(counts) == 0
    alpha = np.where(unknown, 0, 255).astype(np.uint8)
    return np.stack([grey, alpha], axis=-1)


def encode_pgm(img: np.ndarray, comment: str = "") -> bytes:
    """Binary PGM (P5, maxval 255) of an (H, W) uint8 image, row 0 first."""
    a = np.ascontiguousarray(img, dtype=np.uint8)
    if a.ndim != 2:
        raise ValueError(f"a PGM image must be (H, W), got {a.shape}")
    head = b"P5\n"
    if comment:
        head += b"".join(b"# " + line.encode("ascii", "replace") + b"\n"
                         for line in comment.splitlines())
    head += b"%d %d\n255\n" % (a.shape[1], a.shape[0])
    return head + a.tobytes()


def _fmt(v: float) -> str:
    # repr gives the shortest text that reads back to the same float
    v = float(v)
    if v == 0.0:
        return "0.0"
    return repr(v)


def map_yaml(image_name: str, resolution_m: float, origin, mode: str) -> str:
    """The map_server YAML text."""
    if any(c in image_name for c in "\n:#'\"") or image_name != image_name.strip():
        raise ValueError(f"image file name {image_name!r} cannot be written in a map YAML")
    return (
        f"image: {image_name}\n"
        f"mode: {mode}\n"
        f"resolution: {_fmt(resolution_m)}\n"
        f"origin: [{_fmt(origin[0])}, {_fmt(origin[1])}, {_fmt(origin[2])}]\n"
        f"negate: 0\n"
        f"occupied_thresh: {OCCUPIED_THRESH}\n"
        f"free_thresh: {FREE_THRESH}\n"
    )


def export_ros(target, prob, cell_cm: float, x0_cm: float, y0_cm: float, *,
               counts=None, mode: str = "trinary", name: str = "map") -> tuple[Path, Path]:
    """Write a ROS map_server / nav2 map (YAML + image).

    Parameters
    ----------
    target : str or Path
        A folder (created if missing; files ``<name>.yaml`` and
        ``<name>.pgm`` / ``<name>.png`` go in it) or a path ending in
        ``.yaml`` / ``.yml`` (the image goes beside it, same stem).
    prob : (H, W) array_like of float
        p(occupied), row 0 on top (largest y).
    cell_cm, x0_cm, y0_cm : float
        Grid frame (centre of cell (0, 0); row i at y0 - i cell).
    counts : (H, W) array_like, optional
        Observations per cell: never-observed cells are written as unknown.
    mode : {"trinary", "scale"}
    name : str
        File stem when ``target`` is a folder.

    Returns
    -------
    (yaml_path, image_path)
    """
    if mode not in MODES:
        raise ValueError(f"ROS map mode must be one of {', '.join(MODES)}, got {mode!r}")
    p = np.asarray(prob, dtype=float)
    if p.ndim != 2 or min(p.shape) < 1:
        raise ValueError(f"a map must be a non-empty 2-D array, got shape {p.shape}")
    if counts is not None and np.shape(counts) != p.shape:
        raise ValueError(f"counts shape {np.shape(counts)} does not match the map's {p.shape}")
    if not (math.isfinite(cell_cm) and cell_cm > 0):
        raise ValueError(f"cell size must be positive, got {cell_cm!r}")
    target = Path(target)
    if target.suffix.lower() in (".yaml", ".yml"):
        folder, stem = target.parent, target.stem
        yaml_path = target
    else:
        folder, stem = target, name
        if folder.exists() and not folder.is_dir():
            raise NotADirectoryError(f"{folder} is a file: give a folder or a .yaml path "
                                     "for the ROS map")
        folder.mkdir(parents=True, exist_ok=True)
        yaml_path = folder / f"{stem}.yaml"
    origin = ros_origin_m(p.shape, cell_cm, x0_cm, y0_cm)
    if mode == "trinary":
        image_path = folder / f"{stem}.pgm"
        data = encode_pgm(trinary_image(p, counts),
                          comment=f"irmap map, {cell_cm} cm cells, origin {origin[0]} {origin[1]} m")
    else:
        image_path = folder / f"{stem}.png"
        data = encode_png_la(scale_image(p, counts))
    # the image first: a YAML never points at an image that is not there
    atomic_write_bytes(image_path, data)
    atomic_write_text(yaml_path, map_yaml(image_path.name, cell_cm / 100.0, origin, mode))
    return yaml_path, image_path


def encode_png_la(img: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 2) grey + alpha uint8 image."""
    a = np.asarray(img)
    if a.ndim != 3 or a.shape[2] != 2:
        raise ValueError(f"a grey + alpha image must be (H, W, 2), got {a.shape}")
    from PIL import Image  # Pillow only when a file is written

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(a, dtype=np.uint8), mode="LA").save(buf, format="PNG")
    return buf.getvalue()


def export_session_ros(target, session, *, mode: str = "trinary", name: str = "map"):
    """:func:`export_ros` of a :class:`~irmap_gui.store.session.Session`'s map."""
    return export_ros(target, session.probability(), session.cell_cm, session.x0_cm,
                      session.y0_cm, counts=session.counts, mode=mode, name=name)


__all__ = ["export_ros", "export_session_ros", "ros_origin_m", "trinary_image", "scale_image",
           "encode_pgm", "encode_png_la", "map_yaml"]
