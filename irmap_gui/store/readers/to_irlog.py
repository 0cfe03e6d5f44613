"""A log of any format written as an ``.irlog``: its scans encoded as our own wire frames.

Each scan becomes an ``$ODO`` frame (its pose, mm and milli-degrees) and a
``$SCAN`` frame (ranges in whole mm, 0 = no return) at the same device time,
after one ``$ID`` with the beam layout; the header's ``sensor`` keeps the
exact :class:`SensorSpec`, so a replay of the ``.irlog`` maps with the same
sensor as the original. A scan too wide for one frame (a URG's 682 beams)
goes as ``$SCANP`` parts, which the decoder joins (docs/protocol.md). What
the wire cannot carry is said, not dropped silently: scans of more than
``MAX_BEAMS`` beams are refused.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from irmap_gui.device import protocol as wire
from irmap_gui.errors import UserError
from irmap_gui.store.irlog import LogWriter
from irmap_gui.store.readers.base import spec_to_dict

U32 = 2**32 - 1


def _pose_fields(pose):
    return (int(round(pose.x_cm * 10.0)), int(round(pose.y_cm * 10.0)),
            int(round(math.degrees(pose.theta_rad) * 1000.0)))


def write_irlog(log, out, *, overwrite: bool = False, progress=None) -> int:
    """Write ``log`` (a :class:`ReadLog` or a Replay) as the ``.irlog`` ``out``; returns scans written.

    The file is written beside ``out`` and moved over it at the end: a reader
    (or a crash) sees the old file or the whole new one.
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise UserError(f"{out} already exists; pass --overwrite (-f) to replace it")
    spec = log.spec
    if spec.n_beams > wire.MAX_BEAMS:
        raise UserError(f"{log.path}: scans of {spec.n_beams} beams do not fit the .irlog wire "
                        f"format (at most {wire.MAX_BEAMS} beams)")
    step_mdeg = int(round(spec.angular_step_deg * 1000.0))
    # in the sensor's frame, as the assembler checks it against the spec; a fan
    # that is not symmetric about the heading is turned by the mount (base.spec_from_layout)
    first_mdeg = int(round(math.degrees(float(spec.beam_angles_rad[0])) * 1000.0))
    period_ms = min(max(int(round(spec.scan_period_s * 1000.0)), 1), 60000)
    n = len(log)
    t0 = None
    meta = {"source": f"irmap convert ({getattr(log, 'format', 'irlog')})",
            "converted_from": str(log.path), "scans": n, "sensor": spec_to_dict(spec)}
    tmp = out.with_name(f".{out.name}.{os.getpid()}.part")
    try:
        with LogWriter(tmp, meta, overwrite=True) as w:
            first_host = None
            for i in range(n):
                s = log.scan(i)
                if t0 is None:
                    t0 = s.t_s
                    first_host = s.host_t_s if math.isfinite(s.host_t_s) else 0.0
                    w.write_rx(wire.encode_identity(spec.model[:32] or "unknown", "converted",
                                                    spec.n_beams, first_mdeg, step_mdeg,
                                                    period_ms), first_host)
                t_ms = int(round((s.t_s - t0) * 1000.0))
                if not 0 <= t_ms <= U32:
                    raise UserError(f"{log.path}: scan {i} is {t_ms} ms from the first; the wire's "
                                    "device time runs 0 to 2^32 ms forwards only")
                host = s.host_t_s if math.isfinite(s.host_t_s) else first_host + t_ms / 1000.0
                if s.pose is not None:
                    w.write_rx(wire.encode_odometry(t_ms, *_pose_fields(s.pose)), host)
                try:
                    line = wire.encode_scan_frames(i % (U32 + 1), t_ms,
                                                   wire.ranges_mm_from_cm(s.ranges_cm))
                except wire.ProtocolError as exc:
                    raise UserError(f"{log.path}: scan {i} cannot be written as a $SCAN frame "
                                    f"({exc})") from None
                for frame in line.splitlines(keepends=True):  # one record a line, as received
                    w.write_rx(frame, host)
                if progress is not None and i % 256 == 0:
                    progress(i, n)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    if progress is not None:
        progress(n, n)
    return n


def rounded_scans(log):
    """The scans of ``log`` as the ``.irlog`` carries them: ranges in whole mm, poses in mm and mdeg."""
    from irmap_gui.core.scan import Pose, Scan

    out = []
    for i in range(len(log)):
        s = log.scan(i)
        mm = np.asarray(wire.ranges_mm_from_cm(s.ranges_cm), dtype=float)
        cm = np.where(mm == 0, np.nan, mm / 10.0)
        pose = None
        if s.pose is not None:
            x, y, th = _pose_fields(s.pose)
            pose = Pose(x / 10.0, y / 10.0, math.radians(th / 1000.0))
        out.append(Scan(s.seq, s.t_s, cm, pose, s.host_t_s))
    return out
