"""CARMEN logs (plain or gzipped): ``FLASER``, ``RLASER``, ``ROBOTLASER1``, ``ODOM``, ``PARAM``.

One message a line, fields separated by spaces, distances in metres, angles
in radians, three trailing fields ``timestamp hostname logger_timestamp``.
The laser messages carry the robot's odometry pose, which becomes the scan's
pose; ``ROBOTLASER1`` also carries the beam layout. Readings at or above
81.9 m (the LMS200's "nothing seen") are no return. Field mapping and
limits: ``docs/log-formats.md``.
"""

from __future__ import annotations

import gzip
import math
import zlib
from pathlib import Path

import numpy as np

from irmap_gui.core.spec import MountPose, SensorSpec
from irmap_gui.store.readers.base import (LogReadError, ReadLog, ReadProblem, ScanTable,
                                          TableBuilder, spec_from_layout)

#: Readings at or above this (metres) mean no return (the LMS200's 81.91 m code).
NO_RETURN_M = 81.9
# A pose farther than this from the log's origin is a damaged line, not a building.
MAX_POSE_M = 1e6
#: R_max for mapping when the file gives the LMS200's code as its maximum.
DEFAULT_MAX_RANGE_M = 8.0
LASERS = ("FLASER", "RLASER", "ROBOTLASER1")


def _open(path: Path):
    with open(path, "rb") as fh:
        magic = fh.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rb")
    return open(path, "rb")


class _Bad(ValueError):
    pass


def _floats(words, i, n, what):
    if i + n > len(words):
        raise _Bad(f"{what}: the line ends after {len(words)} fields")
    try:
        vals = [float(w) for w in words[i:i + n]]
    except ValueError:
        raise _Bad(f"{what}: {' '.join(words[i:i + n])[:60]!r} is not numbers") from None
    if not all(math.isfinite(v) for v in vals):
        raise _Bad(f"{what}: not a finite number")
    return vals


def _count(words, i, what):
    (v,) = _floats(words, i, 1, what)
    if v != int(v) or not 0 < v <= 10000:
        raise _Bad(f"{what} {words[i]!r} is not a beam count")
    return int(v)


def _parse_laser(words):
    """(layout or None, ranges_m, robot pose (x, y, theta), t_s, logger_t_s)."""
    kind = words[0]
    if kind == "ROBOTLASER1":
        _floats(words, 1, 1, "laser_type")
        start, fov, res, rmax, _acc, _mode = _floats(words, 2, 6, "beam layout")
        n = _count(words, 8, "num_readings")
        ranges = _floats(words, 9, n, "range readings")
        i = 9 + n
        nrem = _count(words, i, "num_remissions") if words[i:i + 1] != ["0"] else 0
        i += 1 + nrem
        vals = _floats(words, i, 6 + 5 + 1, "poses, velocities and timestamp")
        robot = vals[3:6]
        t_s = vals[11]
        layout = (start, res if res > 0 else (fov / (n - 1) if n > 1 else 0.0), rmax)
        logger = _floats(words, i + 13, 1, "logger_timestamp")[0]
        return layout, ranges, robot, t_s, logger
    n = _count(words, 1, "num_readings")
    ranges = _floats(words, 2, n, "range readings")
    i = 2 + n
    vals = _floats(words, i, 7, "poses and timestamp")
    robot = vals[3:6]          # odom_x odom_y odom_theta: the odometry pose
    logger = _floats(words, i + 8, 1, "logger_timestamp")[0]
    return None, ranges, robot, vals[6], logger


def read_carmen(path, spec: SensorSpec | None = None, *, cancel=None) -> ReadLog:
    """Read a CARMEN log; ``spec`` (``--sensor``) overrides the layout the file tells.

    Raises
    ------
    LogReadError
        The file is missing, or holds no laser message at all.
    """
    path = Path(path)
    if not path.is_file():
        raise LogReadError(f"{path}: no such log file")
    problems: list[ReadProblem] = []
    params: dict[str, str] = {}
    rows = TableBuilder(7, np.float64)        # seq, t, host, has pose, x, y, theta
    ranges_cm = None                          # a TableBuilder of float64 (decimal text is no float32)
    layout_by_kind: dict[str, tuple] = {}
    kinds: dict[str, int] = {}
    n_beams = None
    records = 0
    line_no = 0
    laser_kind = None
    with _open(path) as fh:
        try:
            for line_no, raw in enumerate(fh, 1):
                if cancel is not None and line_no % 4096 == 0 and cancel():
                    raise LogReadError(f"reading {path} was cancelled")
                try:
                    text = raw.decode("ascii")
                except UnicodeDecodeError:
                    problems.append(ReadProblem(str(path), f"line {line_no}", "not ASCII text"))
                    continue
                words = text.split()
                if not words or words[0].startswith("#"):
                    continue
                kind = words[0]
                if not raw.endswith(b"\n"):
                    # every message ends its line: one without its end was cut, and even
                    # when it parses its last number may have lost digits
                    problems.append(ReadProblem(str(path), f"line {line_no}",
                                                f"{kind[:20]} cut short (the file ends mid-line)"))
                    break
                records += 1
                kinds[kind] = kinds.get(kind, 0) + 1
                try:
                    if kind == "PARAM":
                        if len(words) < 3:
                            raise _Bad("PARAM needs a name and a value")
                        params[words[1]] = words[2]
                    elif kind == "ODOM":
                        _floats(words, 1, 7, "ODOM x y theta tv rv accel timestamp")
                    elif kind in LASERS:
                        # the first laser kind met is the one mapped (a front and a rear
                        # laser make one map each)
                        layout, ranges, robot, t_s, logger = _parse_laser(words)
                        if laser_kind is None:
                            laser_kind = kind
                        if kind != laser_kind:
                            continue
                        if n_beams is None:
                            n_beams = len(ranges)
                            ranges_cm = TableBuilder(n_beams, np.float64)
                            if layout is not None:
                                layout_by_kind[kind] = layout
                        elif len(ranges) != n_beams:
                            raise _Bad(f"{len(ranges)} readings where the log's scans have {n_beams}")
                        if not all(abs(v) < MAX_POSE_M for v in robot[:2]):
                            raise _Bad(f"robot pose ({robot[0]:g}, {robot[1]:g}) m is out of range "
                                       f"(more than {MAX_POSE_M:g} m from the origin)")
                        r = np.asarray(ranges, dtype=float)
                        cm = np.full(r.shape, np.nan)
                        ok = (r > 0) & (r < NO_RETURN_M)        # no overflow for huge values
                        cm[ok] = r[ok] * 100.0
                        rows.append((rows.n, t_s, logger, 1.0,
                                     robot[0] * 100.0, robot[1] * 100.0, robot[2]))
                        ranges_cm.append(cm)
                except _Bad as exc:
                    problems.append(ReadProblem(str(path), f"line {line_no}", f"{kind}: {exc}"))
        except (EOFError, OSError, zlib.error) as exc:
            problems.append(ReadProblem(str(path), f"line {line_no + 1}",
                                        f"the compressed file is damaged or cut short ({exc})"))
    if not rows.n:
        detail = f"; first problem: {problems[0]}" if problems else ""
        raise LogReadError(f"{path}: no laser message (FLASER, RLASER, ROBOTLASER1) to map{detail}")
    if spec is None:
        spec = _spec(laser_kind, n_beams, layout_by_kind.get(laser_kind), params)
    elif spec.n_beams != n_beams:
        raise LogReadError(f"{path}: the scans have {n_beams} beams; sensor {spec.model} "
                           f"has {spec.n_beams}")
    scans = ScanTable(rows.array(), ranges_cm.array())
    return ReadLog(path, "carmen", spec, scans, problems,
                   meta={"messages": dict(sorted(kinds.items())), "laser": laser_kind,
                         "params": params},
                   records=records)


def _param(params, names, default):
    for n in names:
        try:
            v = float(params[n])
        except (KeyError, ValueError):
            continue
        if math.isfinite(v):
            return v
    return default


def _spec(kind, n, layout, params) -> SensorSpec:
    """The scanner as the log tells it: ROBOTLASER1's layout, else a 180 degree fan and ``PARAM``\\ s."""
    side = "rear" if kind == "RLASER" else "front"
    offset = _param(params, [f"robot_{side}laser_offset"], 0.0)
    if layout is not None:
        start, step, rmax = layout
    else:
        fov = math.radians(_param(params, [f"laser_{side}_laser_fov"], 180.0))
        # 180 readings over 180 degrees are 1 degree apart (the LMS200's -90..+89);
        # 181 readings span it end to end
        step = fov / n if n % 2 == 0 else fov / max(n - 1, 1)
        start = -fov / 2.0
        rmax = _param(params, [f"robot_{side}_laser_max", "robot_front_laser_max"], NO_RETURN_M)
    if kind == "RLASER":
        start += math.pi
    if rmax >= NO_RETURN_M or rmax <= 0:
        rmax = DEFAULT_MAX_RANGE_M
    return spec_from_layout(f"CARMEN {kind}", n, start, step, min_range_cm=0.0,
                            max_range_cm=rmax * 100.0, period_s=0.2,
                            mount=MountPose(offset * 100.0, 0.0, 0.0))
