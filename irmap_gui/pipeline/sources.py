"""Where the pipeline's scans come from: one small interface for every source.

A :class:`ScanSource` is random access to the scans so far: ``len(source)``,
``source.scan(i)``, ``source.host_times`` (the replay clock's input) and
``close()``. Three kinds feed the pipeline, all through the same decoder ->
assembler -> ``Scan`` path:

- a recorded log: :func:`open_log_source` gives, for an ``.irlog``, the
  :class:`~irmap_gui.store.replay.Replay`, which decodes the log as live
  data and keeps the scans it decoded (the one scan cache); for a CARMEN
  log, a ROS 2 bag or an MCAP file (recognised from the content), a
  :class:`~irmap_gui.store.readers.ReadLog` with the same interface and the
  sensor the file describes (``source.spec``);
- a live link (a serial port): its frames go through a
  :class:`~irmap_gui.device.assembler.ScanAssembler` into a growing
  :class:`ScanList`;
- the in-process virtual robot: :func:`start_virtual_robot` runs the
  simulator behind a pseudo-terminal, which is then opened as a live link.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from irmap_gui.core.scan import Scan
from irmap_gui.core.spec import SensorSpec

#: The bundled virtual robots: world name -> label shown to the user.
VIRTUAL_ROBOTS = {
    "lecture_room": "Virtual PB9-01 — lecture room",
    "office_thin": "Virtual PB9-01 — office, thin walls",
    "corridor_doors": "Virtual PB9-01 — corridor with doors",
    "cluttered_lab": "Virtual PB9-01 — cluttered lab",
    "loop_ring": "Virtual PB9-01 — corridor ring (loop)",
    "calibration_rig": "Virtual PB9-01 — calibration rig",
}

from irmap_gui.pipeline.live_urg import VIRTUAL_URGS  # noqa: E402  (the virtual URG-04LX entries)


class ScanSource(Protocol):
    """Random access to scans: ``len(source)`` and ``source.scan(i)``."""

    def __len__(self) -> int: ...

    def scan(self, i: int) -> Scan: ...


class ScanList:
    """A growing in-memory :class:`ScanSource` (the scans of a live session)."""

    def __init__(self, scans=()):
        self._scans: list[Scan] = list(scans)

    def __len__(self) -> int:
        return len(self._scans)

    def scan(self, i: int) -> Scan:
        return self._scans[i]

    def append(self, scan: Scan) -> None:
        self._scans.append(scan)

    def host_time(self, i: int) -> float:
        return float(self._scans[i].host_t_s)

    @property
    def host_times(self) -> np.ndarray:
        return np.array([s.host_t_s for s in self._scans], dtype=float)

    def close(self) -> None:
        pass


def open_log_source(path, spec: SensorSpec, *, sensor: SensorSpec | None = None,
                    scan_topic: str | None = None, odom_topic: str | None = None,
                    progress=None, cancel=None):
    """Any supported log as a :class:`ScanSource` (raises the store's clear errors).

    ``spec`` is the sensor of an ``.irlog`` whose header names none; a log
    that describes its scanner (a CARMEN log, a LaserScan) brings its own, in
    ``source.spec``. ``sensor`` (``--sensor``) overrides what any file tells.
    ``scan_topic`` and ``odom_topic`` choose among several topics of a bag or
    an MCAP file.
    """
    from irmap_gui.store.readers import open_log_file

    return open_log_file(path, sensor, default_spec=spec, scan_topic=scan_topic,
                         odom_topic=odom_topic, progress=progress, cancel=cancel)


def log_settings(settings, app_spec: SensorSpec, spec: SensorSpec, spec_from_log: bool,
                 taken_r_max: float | None):
    """The mapper settings for a log just opened, and the R_max taken from it.

    A log that names its own scanner maps to that scanner's R_max unless R_max
    was set to something else than the app's sensor's; ``taken_r_max`` (what
    this returned for the log before) is undone for the next log, so one that
    names no scanner maps to the app's R_max again.
    """
    import dataclasses

    r_max = settings.r_max_cm
    if r_max == taken_r_max:
        r_max = app_spec.r_max_cm
    if spec_from_log and r_max == app_spec.r_max_cm:
        r_max = float(spec.r_max_cm)
    if r_max != settings.r_max_cm:
        settings = dataclasses.replace(settings, r_max_cm=float(r_max))
    return settings, (r_max if spec_from_log else None)


def start_virtual_robot(world: str, *, seed: int = 0, speed: float = 1.0, start=None,
                        odom_scale: float = 0.0, odom_drift: float = 0.0):
    """Start the virtual robot of ``world`` on a pseudo-terminal.

    ``odom_scale`` (0.02: the odometry reads 2 % long) and ``odom_drift``
    (°/m, counter-clockwise positive) make its odometry wrong the way a real
    robot's is (:func:`irmap_gui.device.link.virtual_world`).

    Returns
    -------
    (handle, label)
        The handle has ``.path`` (the port to open as a live link) and
        ``.stop()``; the label names the robot for the user.
    """
    if start is None:
        from irmap_gui.device.virtual_port import start_pty as start
    label = VIRTUAL_ROBOTS.get(world, f"Virtual PB9-01 — {world}")
    if odom_scale or odom_drift:
        from irmap_gui.device.link import virtual_world

        label += f" (odometry {100 * odom_scale:+g} %, {odom_drift:+g} °/m)"
        world = virtual_world(world, odom_scale, odom_drift)
    handle = start(world, seed=int(seed), speed=float(speed))
    return handle, label
