"""ROS 2 messages to scans: what the bag and MCAP readers share.

``sensor_msgs/msg/LaserScan`` gives the ranges and the beam layout;
``nav_msgs/msg/Odometry`` or ``tf2_msgs/msg/TFMessage`` (the ``odom`` ->
``base_link`` transform) give the pose, interpolated at each scan's stamp.
Both readers hand over decoded messages with the same attribute names.
"""

from __future__ import annotations

import math
from array import array

import numpy as np

from irmap_gui.core.spec import SensorSpec
from irmap_gui.store.readers.base import (LogReadError, ReadLog, ReadProblem, ScanTable,
                                          TableBuilder, interpolate_poses, spec_from_layout)

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
#: Frames whose transform is the robot's odometry pose (REP 105).
ODOM_FRAMES = ("odom",)
BASE_FRAMES = ("base_link", "base_footprint")


def normalise_type(name: str) -> str:
    """``sensor_msgs/LaserScan`` and ``sensor_msgs/msg/LaserScan`` are the same type."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else name


def choose_topics(path, topics: dict[str, str], scan_topic=None, odom_topic=None):
    """(scan topic, odometry topic or None, its type) from ``{topic: type}``.

    The user's choice when given (checked), the only candidate otherwise;
    several candidates and no choice is an error listing them.
    """
    scans = sorted(t for t, ty in topics.items() if ty == LASER_SCAN)
    odoms = sorted(t for t, ty in topics.items() if ty in (ODOMETRY, TF))
    if scan_topic is not None:
        if topics.get(scan_topic) != LASER_SCAN:
            raise LogReadError(f"{path}: no LaserScan topic {scan_topic!r}; "
                               f"LaserScan topics: {', '.join(scans) or 'none'}")
    elif len(scans) == 1:
        scan_topic = scans[0]
    elif not scans:
        raise LogReadError(f"{path}: no sensor_msgs/msg/LaserScan topic "
                           f"(topics: {', '.join(sorted(topics)) or 'none'})")
    else:
        raise LogReadError(f"{path}: several LaserScan topics ({', '.join(scans)}); "
                           "choose one with --scan-topic")
    if odom_topic is not None:
        if topics.get(odom_topic) not in (ODOMETRY, TF):
            raise LogReadError(f"{path}: no Odometry or TFMessage topic {odom_topic!r}; "
                               f"candidates: {', '.join(odoms) or 'none'}")
    else:
        plain = [t for t in odoms if topics[t] == ODOMETRY]
        if len(plain) == 1:
            odom_topic = plain[0]
        elif len(plain) > 1:
            raise LogReadError(f"{path}: several Odometry topics ({', '.join(plain)}); "
                               "choose one with --odom-topic")
        elif len(odoms) == 1:
            odom_topic = odoms[0]
        elif len(odoms) > 1:
            odom_topic = "/tf" if "/tf" in odoms else None
            if odom_topic is None:
                raise LogReadError(f"{path}: several TFMessage topics ({', '.join(odoms)}); "
                                   "choose one with --odom-topic")
    return scan_topic, odom_topic, topics.get(odom_topic)


def _stamp(header) -> float:
    return float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def odometry_sample(msg, msgtype: str):
    """[(t_s, x_cm, y_cm, theta)] of an Odometry or a TFMessage (only odom -> base)."""
    if msgtype == ODOMETRY:
        p = msg.pose.pose
        return [(_stamp(msg.header), p.position.x * 100.0, p.position.y * 100.0,
                 _yaw(p.orientation))]
    out = []
    for tr in msg.transforms:
        parent = tr.header.frame_id.lstrip("/")
        child = tr.child_frame_id.lstrip("/")
        if parent in ODOM_FRAMES and child in BASE_FRAMES:
            t = tr.transform
            out.append((_stamp(tr.header), t.translation.x * 100.0, t.translation.y * 100.0,
                        _yaw(t.rotation)))
    return out


class ScanCollector:
    """LaserScan and odometry messages in, scans with poses out."""

    def __init__(self, path, fmt: str, spec: SensorSpec | None, scan_topic, odom_topic):
        self.path, self.fmt, self.spec = path, fmt, spec
        self.scan_topic, self.odom_topic = scan_topic, odom_topic
        # the scans as they come: (t_s, host_t_s) and the ranges in metres as given
        # (NaN where not a reading), float32 as a LaserScan carries them
        self.times = TableBuilder(2, np.float64)
        self.ranges: TableBuilder | None = None
        self.odom = TableBuilder(4, np.float64)   # t_s, x_cm, y_cm, theta
        self.log_times = array("q")
        self.layout = None
        self.problems: list[ReadProblem] = []
        self.records = 0

    def laser(self, msg, host_t_s: float, where: str, log_time: int | None = None) -> None:
        """One LaserScan; ``log_time`` (ns), where given, orders scans of the same stamp."""
        self.records += 1
        with np.errstate(invalid="ignore"):   # a signalling NaN in the float32s is still no reading
            ranges = np.asarray(msg.ranges, dtype=float)
        layout = (len(ranges), float(msg.angle_min), float(msg.angle_increment),
                  float(msg.range_min), float(msg.range_max), float(msg.scan_time))
        if self.layout is None:
            if layout[0] < 1 or not (math.isfinite(layout[2]) and layout[2] > 0):
                self.problems.append(ReadProblem(str(self.path), where,
                                                 f"LaserScan with {layout[0]} beams and angle_increment "
                                                 f"{layout[2]!r}: no usable beam layout"))
                return
            self.layout = layout
        elif layout[:3] != self.layout[:3]:
            self.problems.append(ReadProblem(str(self.path), where,
                                             f"LaserScan layout changed ({layout[0]} beams from "
                                             f"{layout[1]:.4f} rad); scan skipped"))
            return
        lo, hi = layout[3], layout[4]
        ok = np.isfinite(ranges) & (ranges >= lo) & (ranges <= hi) & (ranges > 0)
        if self.ranges is None:
            self.ranges = TableBuilder(layout[0], np.float32)
        self.ranges.append(np.where(ok, ranges, np.nan))
        self.times.append((_stamp(msg.header), host_t_s))
        if log_time is not None:
            self.log_times.append(int(log_time))

    def odometry(self, msg, msgtype: str) -> None:
        self.records += 1
        for o in odometry_sample(msg, msgtype):
            self.odom.append(o)

    def result(self, meta: dict) -> ReadLog:
        if not self.times.n:
            detail = f"; first problem: {self.problems[0]}" if self.problems else ""
            raise LogReadError(f"{self.path}: no LaserScan message on {self.scan_topic}{detail}")
        n, first, step, lo, hi, period = self.layout
        spec = self.spec
        if spec is None:
            spec = spec_from_layout(f"LaserScan {self.scan_topic}", n, first, step,
                                    min_range_cm=lo * 100.0, max_range_cm=hi * 100.0,
                                    period_s=period if period > 0 else 0.1)
        elif spec.n_beams != n:
            raise LogReadError(f"{self.path}: the scans of {self.scan_topic} have {n} beams; "
                               f"sensor {spec.model} has {spec.n_beams}")
        odom = self.odom.array()
        # sorted as tuples sort: by time, then x, y, theta
        odom = odom[np.lexsort(odom.T[::-1])]
        t_pose, poses = odom[:, 0].copy(), odom[:, 1:].copy()
        times = self.times.array()
        if len(self.log_times) == len(times):
            # as if read in log-time order, then sorted by stamp
            order = np.lexsort((np.arange(len(times)), np.frombuffer(self.log_times, np.int64),
                                times[:, 0]))
        else:
            order = np.argsort(times[:, 0], kind="stable")
        rows = np.full((len(order), 7), np.nan)
        rows[:, 0] = np.arange(len(order))
        rows[:, 1:3] = times[order]
        rows[:, 3] = 0.0
        without = 0
        for i in range(len(rows)):
            pose = interpolate_poses(t_pose, poses, float(rows[i, 1]))
            if pose is None:
                without += 1
            else:
                rows[i, 3:] = (1.0, pose.x_cm, pose.y_cm, pose.theta_rad)
        ranges = self.ranges.array()
        self.ranges = None
        if (np.diff(order) != 1).any():   # a copy only for a file out of time order
            ranges = ranges[order]
        log = ReadLog(self.path, self.fmt, spec, ScanTable(rows, ranges, scale=100.0),
                      self.problems, meta=meta, records=self.records, without_pose=without)
        if not len(odom):
            log.device_problems.append(f"no odometry ({self.odom_topic or 'no Odometry or /tf topic'}"
                                       "): the scans have no pose")
        return log
