"""Export a session as MCAP for Foxglove and Lichtblick, with ``foxglove-sdk``.

The messages are the SDK's typed Foxglove schemas (``foxglove.messages``,
protobuf-encoded), so any MCAP reader with the Foxglove schemas shows them:

- ``/map`` (foxglove.Grid): p(occupied) per cell, one float32 field
  ``occupancy``, frame ``map``; the final map, and with ``map_every`` the
  map as it grew;
- ``/scan`` (foxglove.LaserScan): every scan as read (metres), frame ``laser``;
- ``/scan_corrected`` (foxglove.LaserScan): the same after the corrector (eq. 2);
- ``/tf`` (foxglove.FrameTransform): ``map`` -> ``base_link`` at every scan,
  ``base_link`` -> ``laser`` (the mounting pose) once;
- ``/path`` (foxglove.PosesInFrame): the path so far, every 10 scans and at the end.

Frames and units: metres and radians, REP 103 (x forward, y left). The grid
message's row 0 lies at its pose's corner and rows grow along +y, while our
row 0 is the top (largest y): the rows are flipped on export, and the grid's
pose is the lower-left corner of the lower-left cell. A beam with no return
is ``+inf`` (REP 117: no detection within range).

Times: each message's ``log_time`` is the host time the scan was received;
its ``timestamp`` is the device time of the scan carried onto the host clock
(device time + the median host-minus-device offset of the run), which keeps
the scanner's even spacing. The calibration goes in as the attachment
``calibration.json``; the settings, notes and grid frame as the metadata
record ``irmap``.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from irmap_gui import __version__
from irmap_gui.core.scan import Pose
from irmap_gui.core.spec import PB9_01, SensorSpec
from irmap_gui.store.atomic import atomic_write

TOPIC_MAP = "/map"
TOPIC_SCAN = "/scan"
TOPIC_SCAN_CORRECTED = "/scan_corrected"
TOPIC_TF = "/tf"
TOPIC_PATH = "/path"
TOPIC_PATH_CORRECTED = "/path_corrected"
FRAME_MAP = "map"
FRAME_ROBOT = "base_link"
FRAME_LASER = "laser"
#: /path is published every this many scans (and after the last one).
PATH_EVERY = 10


_FG_QUIET = False


def _fg():
    # foxglove-sdk is imported on first use: it starts a native runtime
    import foxglove
    import foxglove.channels
    import foxglove.messages

    global _FG_QUIET
    if not _FG_QUIET:
        _quiet_sdk_logging(foxglove)
        _FG_QUIET = True
    return foxglove


sdk = _fg  # public: the foxglove SDK, imported on first use with its logging off (see below)


def _quiet_sdk_logging(foxglove) -> None:
    """Turn the SDK's own log messages off, before any sink starts.

    The SDK forwards its log records to Python's ``logging`` from its native
    server threads, taking the interpreter lock to do so. A record logged while
    the server holds one of its locks, at the moment this process calls into
    the server with the interpreter lock held (stop, close, a channel freed),
    deadlocks the process for good. With the SDK's level at CRITICAL it logs
    nothing (it never logs at CRITICAL), so its threads never take the lock.
    Its messages were only about clients going away ("Broken pipe").

    ``set_log_level`` also configures the root logger (a handler, a level):
    that is put back as it was, since the level on the native side is
    what filters.
    """
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        foxglove.set_log_level(logging.CRITICAL)
    finally:
        for h in list(root.handlers):
            if h not in handlers:
                root.removeHandler(h)
        root.setLevel(level)


def time_ns(t_s: float) -> int:
    """Nanoseconds from seconds, exactly rounded (no float drift past 2**53 ns)."""
    sec = math.floor(t_s)
    return int(sec) * 1_000_000_000 + int(round((t_s - sec) * 1e9))


def _timestamp(t_ns: int):
    m = _fg().messages
    return m.Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def yaw_quaternion(theta_rad: float):
    """(x, y, z, w) of a rotation by ``theta_rad`` about +z."""
    return (0.0, 0.0, math.sin(theta_rad / 2.0), math.cos(theta_rad / 2.0))


def grid_message(prob, cell_cm: float, x0_cm: float, y0_cm: float, t_ns: int):
    """A ``foxglove.Grid`` of a probability map (rows flipped: row 0 at the lowest y).

    Parameters
    ----------
    prob : (H, W) array_like of float
        p(occupied), our row 0 on top (largest y).
    cell_cm, x0_cm, y0_cm : float
        Grid frame (centre of cell (0, 0); row i at y0 - i cell).
    t_ns : int
        Timestamp.
    """
    m = _fg().messages
    p = np.asarray(prob, dtype=float)
    h, w = p.shape
    data = np.ascontiguousarray(np.flipud(p).astype("<f4")).tobytes()
    corner_x = (x0_cm - cell_cm / 2.0) / 100.0
    corner_y = (y0_cm - (h - 1) * cell_cm - cell_cm / 2.0) / 100.0
    return m.Grid(
        timestamp=_timestamp(t_ns), frame_id=FRAME_MAP,
        pose=m.Pose(position=m.Vector3(x=corner_x, y=corner_y, z=0.0),
                    orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        column_count=w, cell_size=m.Vector2(x=cell_cm / 100.0, y=cell_cm / 100.0),
        row_stride=w * 4, cell_stride=4,
        fields=[m.PackedElementField(name="occupancy", offset=0,
                                     type=m.PackedElementFieldNumericType.Float32)],
        data=data,
    )


def laser_scan_message(ranges_cm, t_ns: int, spec: SensorSpec = PB9_01):
    """A ``foxglove.LaserScan`` in the laser frame; NaN (no return) becomes +inf."""
    m = _fg().messages
    r = np.asarray(ranges_cm, dtype=float) / 100.0
    r = np.where(np.isfinite(r), r, np.inf)
    angles = spec.beam_angles_rad
    return m.LaserScan(
        timestamp=_timestamp(t_ns), frame_id=FRAME_LASER,
        pose=m.Pose(position=m.Vector3(x=0.0, y=0.0, z=0.0),
                    orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        start_angle=float(angles[0]), end_angle=float(angles[-1]),
        ranges=[float(v) for v in r], intensities=[],
    )


def transform_message(parent: str, child: str, x_cm: float, y_cm: float, theta_rad: float,
                      t_ns: int):
    """A ``foxglove.FrameTransform`` (cm and radians in, metres out)."""
    m = _fg().messages
    qx, qy, qz, qw = yaw_quaternion(theta_rad)
    return m.FrameTransform(
        timestamp=_timestamp(t_ns), parent_frame_id=parent, child_frame_id=child,
        translation=m.Vector3(x=x_cm / 100.0, y=y_cm / 100.0, z=0.0),
        rotation=m.Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


def path_message(trajectory, t_ns: int):
    """A ``foxglove.PosesInFrame`` in ``map`` from (N, >=4) rows [t_s, x_cm, y_cm, theta]."""
    m = _fg().messages
    poses = []
    for row in np.asarray(trajectory, dtype=float).reshape(-1, 4):
        qx, qy, qz, qw = yaw_quaternion(float(row[3]))
        poses.append(m.Pose(position=m.Vector3(x=float(row[1]) / 100.0,
                                               y=float(row[2]) / 100.0, z=0.0),
                            orientation=m.Quaternion(x=qx, y=qy, z=qz, w=qw)))
    return m.PosesInFrame(timestamp=_timestamp(t_ns), frame_id=FRAME_MAP, poses=poses)


def scan_times_ns(scans: Sequence, fallback_epoch_s: float) -> tuple[list[int], list[int]]:
    """(timestamps, log times) in ns for scans: device time on the host clock, host time.

    When no scan has a host time, both are ``fallback_epoch_s + device time``.
    """
    t_dev = np.array([s.t_s for s in scans], dtype=float)
    t_host = np.array([s.host_t_s for s in scans], dtype=float)
    ok = np.isfinite(t_host)
    if ok.any():
        offset = float(np.median(t_host[ok] - t_dev[ok]))
    else:
        offset = float(fallback_epoch_s)
    stamps = [time_ns(offset + t) for t in t_dev]
    logs = [time_ns(h) if np.isfinite(h) else st for h, st in zip(t_host, stamps)]
    # MCAP readers expect log times in order; a host clock step must not reorder
    for i in range(1, len(logs)):
        logs[i] = max(logs[i], logs[i - 1])
    return stamps, logs


def _created_epoch(created: str) -> float:
    import datetime as _dt

    try:
        return _dt.datetime.fromisoformat(created.replace("Z", "+00:00")).timestamp()
    except ValueError:
        return 0.0


def export_mcap(path, session, *, scans: Sequence | None = None, corrector=None,
                spec: SensorSpec | None = None, map_every: int = 0,
                progress: Callable[[int, int], object] | None = None) -> Path:
    """Write a session as an MCAP file, atomically.

    Parameters
    ----------
    path : str or Path
        The target ``.mcap`` file (replaced if it exists).
    session : Session
        Map, grid frame, settings, calibration, notes.
    scans : sequence of Scan, optional
        The scans to publish; default: decoded from the session's raw log.
        Scans without a pose get no transform.
    corrector : object with ``correct_cm``, optional
        For ``/scan_corrected``; default: the session's calibration if any,
        else the sensor profile's (the paper's network for the PB9-01). With
        the ``raw`` correction setting the corrected topic is left out.
    spec : SensorSpec, optional
        Beam layout (the LaserScan angles) and the default mount pose;
        default the session's sensor profile.
    map_every : int
        Also publish the map as it grew, every this many mapped scans, by
        re-running the session's mapper (:meth:`Session.make_mapper`) over the
        scans, so that scrubbing in Foxglove shows the map being built.
        0 (default): only the session's final map.
    progress : callable(done, total), optional
        Called once per scan (from the calling thread).

    Returns
    -------
    Path
    """
    fg = _fg()
    ch = fg.channels
    path = Path(path)
    if spec is None:
        spec = session.sensor_spec()
    if scans is None:
        scans = session.scans(spec=spec)
    scans = list(scans)
    settings = dict(session.settings or {})
    if corrector is None and settings.get("correction", "nn") == "nn":
        cal = session.calibration_object() if session.calibration is not None else None
        if cal is not None:
            corrector = cal.corrector
        else:
            from irmap_gui.core.sensors import default_corrector

            corrector = default_corrector(spec)
    mount = settings.get("mount") or {}
    mount_x = float(mount.get("x_cm", spec.mount.x_cm))
    mount_y = float(mount.get("y_cm", spec.mount.y_cm))
    mount_th = float(mount.get("theta_rad", spec.mount.theta_rad))
    created_s = _created_epoch(session.manifest.created)
    stamps, logs = scan_times_ns(scans, created_s)
    t_end = logs[-1] if logs else time_ns(created_s)
    total = len(scans) + 1
    if map_every < 0:
        raise ValueError(f"map_every must be >= 0, got {map_every}")
    replay_mapper = session.make_mapper(spec) if map_every else None
    # a map made at corrected poses: its transforms and growing map follow them,
    # and the odometry's path is published beside the corrected one
    corrected = {}
    if session.corrected_trajectory is not None:
        corrected = {float(r[0]): Pose(float(r[1]), float(r[2]), float(r[3]))
                     for r in session.corrected_trajectory}

    def write(f):
        ctx = fg.Context()
        tf_ch = ch.FrameTransformChannel(TOPIC_TF, context=ctx)
        scan_ch = ch.LaserScanChannel(TOPIC_SCAN, context=ctx)
        corr_ch = (ch.LaserScanChannel(TOPIC_SCAN_CORRECTED, context=ctx)
                   if corrector is not None else None)
        path_ch = ch.PosesInFrameChannel(TOPIC_PATH, context=ctx)
        corr_path_ch = (ch.PosesInFrameChannel(TOPIC_PATH_CORRECTED, context=ctx)
                        if corrected else None)
        map_ch = ch.GridChannel(TOPIC_MAP, context=ctx)
        writer = fg.open_mcap(f, context=ctx)
        try:
            writer.write_metadata("irmap", {
                "app_version": __version__,
                "session_app_version": session.manifest.app_version,
                "created": session.manifest.created,
                "notes": session.manifest.notes,
                "settings": json.dumps(settings, sort_keys=True),
                "grid": json.dumps({"cell_cm": session.cell_cm, "x0_cm": session.x0_cm,
                                    "y0_cm": session.y0_cm, "rows": session.shape[0],
                                    "cols": session.shape[1]}),
                "scan_index": str(session.scan_index),
            })
            if session.calibration is not None:
                writer.attach(log_time=time_ns(created_s), create_time=time_ns(created_s),
                              name="calibration.json", media_type="application/json",
                              data=json.dumps(session.calibration, indent=1).encode())
            t0 = logs[0] if logs else t_end
            tf_ch.log(transform_message(FRAME_ROBOT, FRAME_LASER, mount_x, mount_y, mount_th,
                                        stamps[0] if stamps else t0), log_time=t0)
            path_rows, corr_rows = [], []
            n_mapped = 0
            for i, scan in enumerate(scans):
                st, lt = stamps[i], logs[i]
                pose = corrected.get(float(scan.t_s)) if corrected else scan.pose
                if pose is not None and replay_mapper is not None:
                    replay_mapper.step(pose, scan.ranges_cm, float(scan.t_s))
                    n_mapped += 1
                    if n_mapped % map_every == 0:
                        g = replay_mapper.grid
                        map_ch.log(grid_message(g.probability(), g.cell_cm, g.x0_cm, g.y0_cm,
                                                st), log_time=lt)
                if pose is not None:
                    tf_ch.log(transform_message(FRAME_MAP, FRAME_ROBOT, pose.x_cm, pose.y_cm,
                                                pose.theta_rad, st), log_time=lt)
                if scan.pose is not None:
                    p = scan.pose
                    path_rows.append((scan.t_s, p.x_cm, p.y_cm, p.theta_rad))
                if corrected and pose is not None:
                    corr_rows.append((scan.t_s, pose.x_cm, pose.y_cm, pose.theta_rad))
                scan_ch.log(laser_scan_message(scan.ranges_cm, st, spec), log_time=lt)
                if corr_ch is not None:
                    corr_ch.log(laser_scan_message(corrector.correct_cm(scan.ranges_cm), st,
                                                   spec), log_time=lt)
                if (i + 1) % PATH_EVERY == 0 or i == len(scans) - 1:
                    if path_rows:
                        path_ch.log(path_message(path_rows, st), log_time=lt)
                    if corr_rows:
                        corr_path_ch.log(path_message(corr_rows, st), log_time=lt)
                if progress is not None:
                    progress(i + 1, total)
            map_ch.log(grid_message(session.probability(), session.cell_cm, session.x0_cm,
                                    session.y0_cm, stamps[-1] if stamps else t_end),
                       log_time=t_end)
        finally:
            writer.close()
        if progress is not None:
            progress(total, total)

    return atomic_write(path, write)
