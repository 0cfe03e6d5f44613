"""Floorplan worlds for the virtual robot: loading, ray casting, ground truth.

A world is a JSON file (``"format": "irmap-world", "version": 1``, described in
``docs/worlds.md``) holding walls (polylines), boxes (polygons or rotated
rectangles), named regions, the robot's start pose and path, an optional
calibration plate and overrides of the sensor and robot defaults. Everything
is in cm and degrees in the file; in memory angles are radians.

Geometry is a flat list of line segments, each with a material (matte,
``glossy`` or ``glass``, as two flag arrays), so the ray caster is one vectorised intersection test of R rays against N segments.
Ground truth is the same geometry rasterised on a map grid (the grid frame of
``docs/architecture.md``: column j at ``x0 + j*cell``, row i at
``y0 - i*cell``, row 0 on top).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from irmap_gui.core.scan import Pose
from irmap_gui.core.spec import PB9_01, SensorSpec
from irmap_gui.errors import FormatError
from irmap_gui.resources import world_path

FORMAT = "irmap-world"
VERSION = 1

#: Defaults of the virtual PB9-01's reflection model (overridable per world
#: in the ``sensor`` section; see docs/simulator.md).
SENSOR_DEFAULTS = {
    "glossy_incidence_deg": 20.0,  # beyond this incidence a glossy surface mirrors the beam
    "glossy_p_lost": 0.75,  # ... and the beam is lost with this probability
    "glossy_p_mirror": 0.25,  # ... or returns along the mirrored path (a long, spurious reading)
    "glass_p_pass": 0.6,  # a beam meeting a glass pane passes through it with this probability
    "glass_incidence_deg": 15.0,  # ... else, nearer the normal than this, it returns weakly from the pane
    "glass_p_mirror": 0.3,  # ... or, more oblique, follows the mirrored path with this probability (else lost)
    "p_dropout": 0.0,  # a return lost at random on any surface
    "sweep_s": 0.16,  # the mirror sweeps beam 0 to beam 90 in this time, ending at the scan's time stamp
    "noise": True,  # Gaussian noise of eq. 1 on the reading
}

#: Defaults of the KOMA-like differential-drive robot.
ROBOT_DEFAULTS = {
    "wheel_base_cm": 32.0,
    "wheel_radius_cm": 5.0,
    "ticks_per_rev": 2048,
    "odometry_noise": 0.0,  # relative std of each wheel's measured travel per step
    "odometry_scale": 0.0,  # distance scale error: 0.02 = the odometry reads 2 % long
    "odometry_drift_deg_per_m": 0.0,  # heading error per metre travelled, counter-clockwise positive
    "odometry_slip_per_s": 0.0,  # wheel slips per second of turning (a step whose travel reads too long)
    "odometry_slip_fraction": 0.5,  # ... by this fraction of the step's travel
    "max_speed_cm_s": 60.0,
    "max_omega_deg_s": 60.0,
    "lookahead_cm": 25.0,
}

#: Surface materials of the world format, and what ``glossy: true`` stands for.
MATERIALS = ("matte", "glossy", "glass")

_TOP_KEYS = {
    "format", "version", "name", "description", "walls", "boxes", "regions",
    "start_pose", "path", "scans", "plate", "sensor", "robot",
}


# --------------------------------------------------------------------------
# validation helpers: every error names the file and the field
# --------------------------------------------------------------------------
class _Ctx:
    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, msg: str):
        raise FormatError(f"{self.source}: {where}: {msg}")

    def number(self, value, where: str, *, lo=None, hi=None, positive=False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(where, f"expected a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            self.fail(where, f"must be finite, got {value!r}")
        if positive and v <= 0:
            self.fail(where, f"must be > 0, got {value!r}")
        if lo is not None and v < lo:
            self.fail(where, f"must be >= {lo}, got {value!r}")
        if hi is not None and v > hi:
            self.fail(where, f"must be <= {hi}, got {value!r}")
        return v

    def boolean(self, value, where: str) -> bool:
        if not isinstance(value, bool):
            self.fail(where, f"expected true or false, got {value!r}")
        return value

    def point(self, value, where: str) -> tuple[float, float]:
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            self.fail(where, f"expected a point [x_cm, y_cm], got {value!r}")
        return (self.number(value[0], f"{where}[0]"), self.number(value[1], f"{where}[1]"))

    def points(self, value, where: str, min_len: int) -> np.ndarray:
        if not isinstance(value, list) or len(value) < min_len:
            self.fail(where, f"expected a list of at least {min_len} points [x_cm, y_cm]")
        return np.array([self.point(p, f"{where}[{i}]") for i, p in enumerate(value)], dtype=float)

    def material(self, item: dict, where: str) -> str:
        """An item's ``material`` (``matte`` by default); ``glossy: true`` is ``material: glossy``."""
        glossy = self.boolean(item.get("glossy", False), f"{where}.glossy")
        mat = item.get("material", "glossy" if glossy else "matte")
        if mat not in MATERIALS:
            self.fail(f"{where}.material", f"expected one of {', '.join(MATERIALS)}, got {mat!r}")
        if glossy and mat != "glossy":
            self.fail(where, f"'glossy: true' contradicts 'material: {mat}'")
        return mat

    def obj(self, value, where: str, allowed: set[str]) -> dict:
        if not isinstance(value, dict):
            self.fail(where, f"expected an object, got {type(value).__name__}")
        unknown = sorted(set(value) - allowed)
        if unknown:
            self.fail(where, f"unknown field(s) {', '.join(unknown)} (allowed: {', '.join(sorted(allowed))})")
        return value


# --------------------------------------------------------------------------
# the world
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Waypoint:
    x_cm: float
    y_cm: float
    speed_cm_s: float


@dataclass(frozen=True)
class Plate:
    """The calibration plate: a flat target perpendicular to the centre beam.

    Its distance (from the sensor, along the centre beam) is set by the host
    with ``$CMD,PLATE,<mm>``; ``distance_cm`` is where it stands at power-on.
    """

    distance_cm: float = 100.0
    width_cm: float = 60.0
    glossy: bool = False


@dataclass(frozen=True, eq=False)
class World:
    """A floorplan: segments with their materials, regions, start pose and path.

    Attributes
    ----------
    name : str
    segments : (N, 4) ndarray of float
        ``x1, y1, x2, y2`` in cm, walls and box edges.
    glossy : (N,) ndarray of bool
        Specular surfaces (``material: glossy``).
    glass : (N,) ndarray of bool or None
        Glass panes (``material: glass``); None means none.
    solids : list of (K, 2) ndarray
        Closed polygons (boxes) whose inside is solid for the ground truth.
    regions : dict of str to (K, 2) ndarray
        Named polygons (``A``, ``B``, ``C``, ``room``, ``interior``, ...).
    start_pose : Pose
    path : tuple of Waypoint
    path_loop : bool
        After the last waypoint, drive the path again from the first.
    scans : int or None
        Number of scans of a standard run in this world (635 in the lecture room).
    plate : Plate or None
    sensor : dict
        The reflection model (:data:`SENSOR_DEFAULTS` with the file's overrides).
    robot : dict
        The drive and odometry (:data:`ROBOT_DEFAULTS` with the file's overrides).
    """

    name: str
    segments: np.ndarray
    glossy: np.ndarray
    glass: np.ndarray | None = None
    solids: list = field(default_factory=list)
    regions: dict = field(default_factory=dict)
    start_pose: Pose = Pose(0.0, 0.0, 0.0)
    path: tuple = ()
    path_loop: bool = False
    scans: int | None = None
    plate: Plate | None = None
    sensor: dict = field(default_factory=lambda: dict(SENSOR_DEFAULTS))
    robot: dict = field(default_factory=lambda: dict(ROBOT_DEFAULTS))
    description: str = ""
    source: str = "<memory>"

    # -- loading -----------------------------------------------------------
    @classmethod
    def load(cls, path_or_name) -> "World":
        """Load a world by bundled name (``lecture_room``) or file path.

        Raises
        ------
        FormatError
            The file is not a valid world; the message names file and field.
        FileNotFoundError
            No such file or bundled world.
        """
        text_name = str(path_or_name)
        looks_like_file = Path(text_name).suffix or "/" in text_name or "\\" in text_name
        if looks_like_file and not Path(text_name).exists():
            raise FileNotFoundError(f"{text_name}: no such world file")
        path = world_path(text_name)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise FormatError(f"{path}: not a UTF-8 text file ({exc.reason})") from exc
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise FormatError(f"{path}: line {exc.lineno} column {exc.colno}: invalid JSON: {exc.msg}") from exc
        return cls.from_dict(data, source=str(path))

    @classmethod
    def from_dict(cls, data, source: str = "<world>") -> "World":
        """Build and validate a world from its parsed JSON object."""
        ctx = _Ctx(source)
        ctx.obj(data, "top level", _TOP_KEYS)
        if data.get("format") != FORMAT:
            ctx.fail("format", f"expected {FORMAT!r}, got {data.get('format')!r}")
        if data.get("version") != VERSION:
            ctx.fail("version", f"version {data.get('version')!r} is not supported (this irmap reads {VERSION})")
        name = data.get("name", Path(source).stem)
        if not isinstance(name, str) or not name:
            ctx.fail("name", "expected a non-empty string")
        description = data.get("description", "")
        if not isinstance(description, str):
            ctx.fail("description", "expected a string")

        segs: list[tuple[float, float, float, float]] = []
        mats: list[str] = []
        solids: list[np.ndarray] = []
        walls = data.get("walls", [])
        if not isinstance(walls, list):
            ctx.fail("walls", "expected a list of walls")
        for i, wall in enumerate(walls):
            where = f"walls[{i}]"
            ctx.obj(wall, where, {"points", "glossy", "material", "closed", "name", "thickness_cm"})
            if "points" not in wall:
                ctx.fail(where, "missing field 'points'")
            pts = ctx.points(wall["points"], f"{where}.points", 2)
            mat = ctx.material(wall, where)
            closed = ctx.boolean(wall.get("closed", False), f"{where}.closed")
            thick = ctx.number(wall.get("thickness_cm", 0.0), f"{where}.thickness_cm", lo=0.0, hi=200.0)
            if closed:
                pts = np.vstack([pts, pts[:1]])
            n_seg = len(pts) - 1
            for k, (a, b) in enumerate(zip(pts[:-1], pts[1:])):
                if np.allclose(a, b):
                    ctx.fail(f"{where}.points", f"two consecutive points are equal ({a[0]:g}, {a[1]:g})")
                if thick == 0.0:
                    segs.append((a[0], a[1], b[0], b[1]))
                    mats.append(mat)
                    continue
                # a thick wall is a solid rectangle along the segment, centred on
                # it, lengthened by half the thickness where it joins a neighbour
                # so that corners close
                joined_before = closed or k > 0
                joined_after = closed or k < n_seg - 1
                rect = _wall_rectangle(a, b, thick, joined_before, joined_after)
                solids.append(rect)
                ring = np.vstack([rect, rect[:1]])
                for p, q in zip(ring[:-1], ring[1:]):
                    segs.append((p[0], p[1], q[0], q[1]))
                    mats.append(mat)

        boxes = data.get("boxes", [])
        if not isinstance(boxes, list):
            ctx.fail("boxes", "expected a list of boxes")
        for i, box in enumerate(boxes):
            where = f"boxes[{i}]"
            ctx.obj(box, where, {"polygon", "center", "size", "angle_deg", "glossy", "material", "name"})
            if "polygon" in box:
                if "center" in box or "size" in box:
                    ctx.fail(where, "give either 'polygon' or 'center' + 'size', not both")
                poly = ctx.points(box["polygon"], f"{where}.polygon", 3)
                if abs(_polygon_area(poly)) < 1e-6:
                    ctx.fail(f"{where}.polygon", "the polygon has no area")
            else:
                for key in ("center", "size"):
                    if key not in box:
                        ctx.fail(where, f"missing field {key!r} (or give 'polygon')")
                cx, cy = ctx.point(box["center"], f"{where}.center")
                if not isinstance(box["size"], list) or len(box["size"]) != 2:
                    ctx.fail(f"{where}.size", "expected [width_cm, height_cm]")
                w = ctx.number(box["size"][0], f"{where}.size[0]", positive=True)
                h = ctx.number(box["size"][1], f"{where}.size[1]", positive=True)
                ang = math.radians(ctx.number(box.get("angle_deg", 0.0), f"{where}.angle_deg"))
                c, s = math.cos(ang), math.sin(ang)
                local = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
                poly = local @ np.array([[c, s], [-s, c]]) + (cx, cy)
            mat = ctx.material(box, where)
            solids.append(poly)
            closed = np.vstack([poly, poly[:1]])
            for a, b in zip(closed[:-1], closed[1:]):
                if not np.allclose(a, b):
                    segs.append((a[0], a[1], b[0], b[1]))
                    mats.append(mat)

        regions: dict[str, np.ndarray] = {}
        reg = data.get("regions", {})
        if not isinstance(reg, dict):
            ctx.fail("regions", "expected an object of name: polygon")
        for rname, poly in reg.items():
            regions[rname] = ctx.points(poly, f"regions.{rname}", 3)

        start = Pose(0.0, 0.0, 0.0)
        if "start_pose" in data:
            sp = ctx.obj(data["start_pose"], "start_pose", {"x_cm", "y_cm", "theta_deg"})
            for key in ("x_cm", "y_cm"):
                if key not in sp:
                    ctx.fail("start_pose", f"missing field {key!r}")
            start = Pose(
                ctx.number(sp["x_cm"], "start_pose.x_cm"),
                ctx.number(sp["y_cm"], "start_pose.y_cm"),
                math.radians(ctx.number(sp.get("theta_deg", 0.0), "start_pose.theta_deg")),
            )

        path: list[Waypoint] = []
        path_loop = False
        if "path" in data:
            p = ctx.obj(data["path"], "path", {"speed_cm_s", "waypoints", "loop"})
            path_loop = ctx.boolean(p.get("loop", False), "path.loop")
            speed = ctx.number(p.get("speed_cm_s", 18.367), "path.speed_cm_s", positive=True, hi=200.0)
            wps = p.get("waypoints", [])
            if not isinstance(wps, list):
                ctx.fail("path.waypoints", "expected a list of [x_cm, y_cm] or [x_cm, y_cm, speed_cm_s]")
            for i, wp in enumerate(wps):
                where = f"path.waypoints[{i}]"
                if not isinstance(wp, list) or len(wp) not in (2, 3):
                    ctx.fail(where, f"expected [x_cm, y_cm] or [x_cm, y_cm, speed_cm_s], got {wp!r}")
                x = ctx.number(wp[0], f"{where}[0]")
                y = ctx.number(wp[1], f"{where}[1]")
                v = ctx.number(wp[2], f"{where}[2]", positive=True, hi=200.0) if len(wp) == 3 else speed
                path.append(Waypoint(x, y, v))

        scans = None
        if "scans" in data:
            s = data["scans"]
            if isinstance(s, bool) or not isinstance(s, int) or s <= 0:
                ctx.fail("scans", f"expected a positive integer, got {s!r}")
            scans = s

        plate = None
        if "plate" in data:
            pl = ctx.obj(data["plate"], "plate", {"distance_cm", "width_cm", "glossy"})
            plate = Plate(
                ctx.number(pl.get("distance_cm", 100.0), "plate.distance_cm", lo=1.0, hi=1000.0),
                ctx.number(pl.get("width_cm", 60.0), "plate.width_cm", positive=True, hi=1000.0),
                ctx.boolean(pl.get("glossy", False), "plate.glossy"),
            )

        sensor = dict(SENSOR_DEFAULTS)
        if "sensor" in data:
            so = ctx.obj(data["sensor"], "sensor", set(SENSOR_DEFAULTS))
            for key, value in so.items():
                where = f"sensor.{key}"
                if key == "noise":
                    sensor[key] = ctx.boolean(value, where)
                elif key in ("glossy_incidence_deg", "glass_incidence_deg"):
                    sensor[key] = ctx.number(value, where, lo=0.0, hi=90.0)
                else:
                    sensor[key] = ctx.number(value, where, lo=0.0, hi=1.0)
            if sensor["glossy_p_lost"] + sensor["glossy_p_mirror"] > 1.0 + 1e-12:
                ctx.fail("sensor", "glossy_p_lost + glossy_p_mirror must not exceed 1")

        robot = dict(ROBOT_DEFAULTS)
        if "robot" in data:
            ro = ctx.obj(data["robot"], "robot", set(ROBOT_DEFAULTS))
            for key, value in ro.items():
                where = f"robot.{key}"
                if key == "ticks_per_rev":
                    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                        ctx.fail(where, f"expected a positive integer, got {value!r}")
                    robot[key] = value
                elif key in ("odometry_noise", "odometry_slip_fraction"):
                    robot[key] = ctx.number(value, where, lo=0.0, hi=0.5 if key == "odometry_noise" else 5.0)
                elif key == "odometry_scale":
                    robot[key] = ctx.number(value, where, lo=-0.5, hi=0.5)
                elif key == "odometry_drift_deg_per_m":
                    robot[key] = ctx.number(value, where, lo=-90.0, hi=90.0)
                elif key == "odometry_slip_per_s":
                    robot[key] = ctx.number(value, where, lo=0.0, hi=100.0)
                else:
                    robot[key] = ctx.number(value, where, positive=True)

        if not segs and plate is None:
            ctx.fail("walls", "the world has no walls, boxes or plate: the scanner would see nothing")
        seg_arr = np.array(segs, dtype=float).reshape(-1, 4)
        return cls(
            name=name, segments=seg_arr, glossy=np.array([m == "glossy" for m in mats], dtype=bool),
            glass=np.array([m == "glass" for m in mats], dtype=bool), solids=solids,
            regions=regions, start_pose=start, path=tuple(path), path_loop=path_loop, scans=scans, plate=plate,
            sensor=sensor, robot=robot, description=description, source=source,
        )

    def __post_init__(self):
        if self.glass is None:
            object.__setattr__(self, "glass", np.zeros(len(self.segments), dtype=bool))

    # -- geometry ------------------------------------------------------------
    def bounds_cm(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` of all segments (cm)."""
        s = self.segments
        if len(s) == 0:
            return (0.0, 0.0, 0.0, 0.0)
        xs = np.concatenate([s[:, 0], s[:, 2]])
        ys = np.concatenate([s[:, 1], s[:, 3]])
        return (float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max()))

    def region_mask(self, name: str, rows: int, cols: int, cell_cm: float,
                    x0_cm: float, y0_cm: float) -> np.ndarray:
        """(rows, cols) bool: cells whose centre lies inside region ``name``."""
        if name not in self.regions:
            known = ", ".join(sorted(self.regions)) or "none"
            raise KeyError(f"world {self.name!r} has no region {name!r} (regions: {known})")
        xs, ys = _cell_centres(rows, cols, cell_cm, x0_cm, y0_cm)
        return points_in_polygon(xs, ys, self.regions[name])

    def rasterise(self, rows: int, cols: int, cell_cm: float, x0_cm: float, y0_cm: float) -> np.ndarray:
        """Ground-truth occupancy on a grid (``docs/evaluation.md``, *Thin walls*).

        A cell is occupied when a solid (a box or a thick wall) overlaps its
        square (an edge passes through its inside, or its centre lies inside
        the solid), or when a zero-thickness wall touches its square. The
        segments are sampled every cell/8. A solid's face lying exactly on a
        cell boundary occupies the cell on the solid's side only; a
        zero-thickness wall on a boundary occupies the cells on both sides
        (a line on the boundary belongs to both squares, and a scanner sees
        it from either).

        Returns
        -------
        (rows, cols) ndarray of bool
        """
        occ = np.zeros((rows, cols), dtype=bool)
        # points exactly on a cell boundary are moved by a hair to the side
        # they belong to; the ends are pulled in, so that a segment ending on
        # a boundary does not claim the cell beyond its end
        eps = cell_cm * 1e-6
        solid_edges = set()
        for poly in self.solids:
            p = np.asarray(poly, dtype=float)
            # the inside lies left of each edge of a counter-clockwise polygon
            side = 1.0 if _polygon_area(p) > 0 else -1.0
            for a, b in zip(p, np.roll(p, -1, axis=0)):
                solid_edges.add(_edge_key(a, b))
                x, y, n = _samples(a, b, cell_cm, eps)
                _mark(occ, x + side * n[0] * eps, y + side * n[1] * eps, cell_cm, x0_cm, y0_cm)
        for x1, y1, x2, y2 in self.segments:
            if _edge_key((x1, y1), (x2, y2)) in solid_edges:
                continue
            x, y, n = _samples((x1, y1), (x2, y2), cell_cm, eps)
            for sgn in (-eps, eps):
                _mark(occ, x + sgn * n[0], y + sgn * n[1], cell_cm, x0_cm, y0_cm)
        if self.solids:
            xs, ys = _cell_centres(rows, cols, cell_cm, x0_cm, y0_cm)
            for poly in self.solids:
                occ |= points_in_polygon(xs, ys, poly)
        return occ

    def segments_with_plate(self, sensor_x: float, sensor_y: float, heading: float,
                            plate_cm: float | None) -> tuple[np.ndarray, np.ndarray]:
        """The world's segments plus the plate standing ``plate_cm`` before the sensor."""
        if self.plate is None or plate_cm is None:
            return self.segments, self.glossy
        c, s = math.cos(heading), math.sin(heading)
        px, py = sensor_x + plate_cm * c, sensor_y + plate_cm * s
        hw = self.plate.width_cm / 2.0
        seg = np.array([[px + hw * s, py - hw * c, px - hw * s, py + hw * c]])
        return (np.vstack([self.segments, seg]), np.append(self.glossy, self.plate.glossy))

    def glass_with_plate(self, plate_cm: float | None) -> np.ndarray:
        """The glass flags matching :meth:`segments_with_plate` (the plate is never glass)."""
        if self.plate is None or plate_cm is None:
            return self.glass
        return np.append(self.glass, False)

    @property
    def has_glass(self) -> bool:
        return bool(self.glass.any())


# --------------------------------------------------------------------------
# ray casting
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class RayHits:
    """Result of casting R rays.

    Attributes
    ----------
    distance_cm : (R,) ndarray
        Distance to the first surface; ``inf`` where nothing is hit.
    segment : (R,) ndarray of int
        Index of the surface hit, -1 for none.
    cos_incidence : (R,) ndarray
        ``|cos|`` of the angle between the ray and the surface normal (1 = head-on).
    glossy : (R,) ndarray of bool
    normal : (R, 2) ndarray
        Unit normal of the surface hit, facing the ray's origin.
    """

    distance_cm: np.ndarray
    segment: np.ndarray
    cos_incidence: np.ndarray
    glossy: np.ndarray
    normal: np.ndarray


def cast_rays(origins, directions, segments, glossy=None, min_t: float = 1e-6) -> RayHits:
    """Cast rays against segments (first hit of each ray).

    Parameters
    ----------
    origins : (R, 2) or (2,) array_like, cm
    directions : (R, 2) array_like
        Unit direction vectors.
    segments : (N, 4) ndarray
        ``x1, y1, x2, y2`` in cm.
    glossy : (N,) ndarray of bool, optional
    min_t : float
        Hits nearer than this (cm) are ignored, so a ray leaving a surface
        does not hit it again.
    """
    d = np.atleast_2d(np.asarray(directions, dtype=float))
    o = np.broadcast_to(np.asarray(origins, dtype=float), d.shape)
    seg = np.asarray(segments, dtype=float).reshape(-1, 4)
    R = d.shape[0]
    if len(seg) == 0:
        return RayHits(np.full(R, np.inf), np.full(R, -1), np.zeros(R), np.zeros(R, bool), np.zeros((R, 2)))
    a = seg[:, :2]
    e = seg[:, 2:] - a  # (N, 2) segment direction
    # solve o + t d = a + u e for (t, u) with Cramer's rule
    denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # cross(d, e)
    wx = a[None, :, 0] - o[:, None, 0]
    wy = a[None, :, 1] - o[:, None, 1]
    # near-parallel pairs divide by ~0; they are masked out below
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = (wx * e[None, :, 1] - wy * e[None, :, 0]) / denom
        u = (wx * d[:, None, 1] - wy * d[:, None, 0]) / denom
    ok = (np.abs(denom) > 1e-12) & (t > min_t) & (u >= 0.0) & (u <= 1.0)
    t = np.where(ok, t, np.inf)
    idx = np.argmin(t, axis=1)
    dist = t[np.arange(R), idx]
    hit = np.isfinite(dist)
    idx = np.where(hit, idx, -1)
    el = np.hypot(e[:, 0], e[:, 1])
    n = np.stack([-e[:, 1] / el, e[:, 0] / el], axis=1)  # (N, 2) unit normals
    nn = np.where(hit[:, None], n[np.maximum(idx, 0)], 0.0)
    dot = np.sum(nn * d, axis=1)
    nn = np.where((dot > 0)[:, None], -nn, nn)  # face the origin
    g = np.zeros(R, bool) if glossy is None else np.where(hit, np.asarray(glossy, bool)[np.maximum(idx, 0)], False)
    return RayHits(dist, idx, np.abs(dot), g, nn)


def beam_directions(heading_rad: float, spec: SensorSpec = PB9_01) -> np.ndarray:
    """(n_beams, 2) unit directions of the beams for a sensor heading (world frame)."""
    ang = heading_rad + spec.beam_angles_rad
    return np.stack([np.cos(ang), np.sin(ang)], axis=1)


def sensor_pose(pose: Pose, spec: SensorSpec = PB9_01) -> tuple[float, float, float]:
    """World ``(x_cm, y_cm, heading_rad)`` of the sensor on a robot at ``pose``."""
    m = spec.mount
    c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    return (pose.x_cm + c * m.x_cm - s * m.y_cm, pose.y_cm + s * m.x_cm + c * m.y_cm, pose.theta_rad + m.theta_rad)


# --------------------------------------------------------------------------
# small geometry helpers
# --------------------------------------------------------------------------
def _cell_centres(rows, cols, cell_cm, x0_cm, y0_cm):
    xs = x0_cm + cell_cm * np.arange(cols)[None, :]
    ys = y0_cm - cell_cm * np.arange(rows)[:, None]
    return np.broadcast_to(xs, (rows, cols)), np.broadcast_to(ys, (rows, cols))


def _mark(grid: np.ndarray, x, y, cell_cm, x0_cm, y0_cm) -> None:
    """Set the cells containing world points (cm); points off the grid are dropped."""
    col = np.floor((np.asarray(x) - x0_cm) / cell_cm + 0.5).astype(np.int64)
    row = np.floor((y0_cm - np.asarray(y)) / cell_cm + 0.5).astype(np.int64)
    ok = (row >= 0) & (row < grid.shape[0]) & (col >= 0) & (col < grid.shape[1])
    grid[row[ok], col[ok]] = True


def _samples(a, b, cell_cm, eps):
    """Points along segment a-b at most cell/8 apart, the ends pulled in by ``eps``; and its left unit normal."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    e = b - a
    length = math.hypot(*e)
    if length == 0.0:
        return a[:1], a[1:], np.zeros(2)
    u = e / length
    n = max(2, int(math.ceil(length / (cell_cm / 8.0))) + 1)
    t = np.linspace(min(eps, length / 2), max(length - eps, length / 2), n)
    return a[0] + t * u[0], a[1] + t * u[1], np.array([-u[1], u[0]])


def _edge_key(a, b) -> frozenset:
    return frozenset(((round(float(a[0]), 6), round(float(a[1]), 6)), (round(float(b[0]), 6), round(float(b[1]), 6))))


def points_in_polygon(x, y, poly) -> np.ndarray:
    """Even-odd test of points against a polygon.

    Parameters
    ----------
    x, y : ndarray, same shape
    poly : (K, 2) array_like
        Vertices, not repeated at the end.

    Returns
    -------
    ndarray of bool, the shape of ``x``
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    p = np.asarray(poly, dtype=float)
    inside = np.zeros(x.shape, dtype=bool)
    j = len(p) - 1
    for i in range(len(p)):
        xi, yi = p[i]
        xj, yj = p[j]
        crosses = (yi > y) != (yj > y)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            xc = (xj - xi) * (y - yi) / (yj - yi) + xi
        inside ^= crosses & (x < xc)
        j = i
    return inside


def _wall_rectangle(a, b, thickness, extend_start, extend_end) -> np.ndarray:
    """(4, 2) corners of a wall of ``thickness`` centred on segment a-b."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    u = (b - a) / np.hypot(*(b - a))
    n = np.array([-u[1], u[0]])
    h = thickness / 2.0
    a2 = a - u * h if extend_start else a
    b2 = b + u * h if extend_end else b
    return np.array([a2 - n * h, b2 - n * h, b2 + n * h, a2 + n * h])


def _polygon_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


# The ground truth lives in irmap_gui.device.truth; these names are still
# importable from here, loaded on first use (truth imports this module).
_TRUTH_NAMES = {"GroundTruth", "ground_truth", "observed_truth", "TRUTH_FORMAT", "TRUTH_VERSION"}


def __getattr__(name):
    if name in _TRUTH_NAMES:
        from irmap_gui.device import truth

        return getattr(truth, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
