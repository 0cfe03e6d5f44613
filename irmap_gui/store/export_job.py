"""One export run over a session: the formats chosen, written in turn.

Used by ``irmap export`` and by the desktop app's export dialog (from a
worker thread), so both write the same files the same way. Each file is
written atomically; a failure stops the run with the files written so far
left in place and the failing one unchanged.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from irmap_gui.store.export_ros import MODES as ROS_MODES


class ExportCancelled(Exception):
    """The run was cancelled between two files (or two scans of the MCAP)."""


@dataclass(frozen=True)
class ExportJob:
    """What to export, and where; None leaves a format out.

    Attributes
    ----------
    png : Path or None
        The map as shown (colour), one pixel per cell.
    png_gray : Path or None
        Plain greyscale map.
    png_scale : int
        Pixels per cell side in both pictures (1: one pixel per cell).
    ros : Path or None
        A folder (``<ros_name>.yaml`` + image inside) or a ``.yaml`` path.
    ros_mode : {"trinary", "scale"}
    ros_name : str
    mcap : Path or None
        MCAP file for Foxglove / Lichtblick.
    mcap_map_every : int
        Also write the map as it grew every this many scans (0: final only).
    csv : Path or None
        Folder for ``trajectory.csv`` and ``scans.csv``.
    crop_margin : int or None
        Cut the pictures and the ROS map to the observed cells plus this many
        cells on each side (their frame moves with the cut); None: whole grid.
    """

    png: Path | None = None
    png_gray: Path | None = None
    png_scale: int = 1
    ros: Path | None = None
    ros_mode: str = "trinary"
    ros_name: str = "map"
    mcap: Path | None = None
    mcap_map_every: int = 0
    csv: Path | None = None
    crop_margin: int | None = None

    def __post_init__(self):
        for name in ("png", "png_gray", "ros", "mcap", "csv"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, Path):
                object.__setattr__(self, name, Path(v))

    @property
    def empty(self) -> bool:
        return all(getattr(self, n) is None for n in ("png", "png_gray", "ros", "mcap", "csv"))

    def validate(self) -> None:
        """Raise ValueError for a job that cannot run (no format, bad mode, clashing paths)."""
        if self.empty:
            raise ValueError("nothing to export: choose at least one format")
        if self.ros_mode not in ROS_MODES:
            raise ValueError(f"ROS map mode must be one of {', '.join(ROS_MODES)}, "
                             f"got {self.ros_mode!r}")
        if not isinstance(self.mcap_map_every, int) or self.mcap_map_every < 0:
            raise ValueError(f"the MCAP map interval must be a whole number of scans >= 0, "
                             f"got {self.mcap_map_every!r}")
        if not isinstance(self.png_scale, int) or not 1 <= self.png_scale <= 64:
            raise ValueError(f"PNG pixels per cell must be a whole number within 1-64, "
                             f"got {self.png_scale!r}")
        if self.crop_margin is not None and (not isinstance(self.crop_margin, int)
                                             or self.crop_margin < 0):
            raise ValueError(f"the crop margin must be a whole number of cells >= 0, "
                             f"got {self.crop_margin!r}")
        seen: dict[Path, str] = {}
        for name, p in (("PNG", self.png), ("greyscale PNG", self.png_gray), ("MCAP", self.mcap)):
            if p is None:
                continue
            other = seen.setdefault(p.resolve(), name)
            if other != name:
                raise ValueError(f"the {other} and the {name} exports would both write {p}")


def run_export(session, job: ExportJob, *,
               progress: Callable[[int, int, str], object] | None = None,
               cancel: threading.Event | None = None) -> list[Path]:
    """Write every format of ``job`` for ``session``.

    Parameters
    ----------
    session : Session
    job : ExportJob
    progress : callable(done, total, label), optional
        ``done`` of ``total`` steps, and what is being written.
    cancel : threading.Event, optional
        Set it to stop at the next file (or MCAP scan); raises ExportCancelled.

    Returns
    -------
    list of Path
        Files written, in order.
    """
    from irmap_gui.store import export_csv, export_mcap, export_png, export_ros

    job.validate()
    need_scans = job.mcap is not None or job.csv is not None
    n_scans = session.scan_index if need_scans else 0
    steps = [(n, w) for n, w in (("png", 1), ("png_gray", 1), ("ros", 1), ("csv", 2),
                                 ("mcap", max(n_scans, 1) + 1))
             if getattr(job, n) is not None]
    total = sum(w for _, w in steps) + (2 if need_scans else 0)
    done = 0
    written: list[Path] = []

    def report(label):
        if progress is not None:
            progress(min(done, total), total, label)

    def check():
        if cancel is not None and cancel.is_set():
            raise ExportCancelled("export cancelled")

    scans = None
    if need_scans:
        report("reading the log")
        check()
        scans = session.scans()
        done += 2

    # pictures and the ROS map may be cut to what was observed
    map_session = session if job.crop_margin is None else session.cropped(job.crop_margin)

    def write_one(name, weight):
        if name == "png":
            report(f"writing {job.png.name}")
            written.append(export_png.export_png(job.png, map_session,
                                                 pixels_per_cell=job.png_scale))
        elif name == "png_gray":
            report(f"writing {job.png_gray.name}")
            written.append(export_png.export_png_gray(job.png_gray, map_session,
                                                      pixels_per_cell=job.png_scale))
        elif name == "ros":
            report("writing the ROS map")
            written.extend(export_ros.export_session_ros(job.ros, map_session,
                                                         mode=job.ros_mode, name=job.ros_name))
        elif name == "csv":
            report("writing the CSV files")
            written.extend(export_csv.export_csv(job.csv, session, scans=scans))
        elif name == "mcap":
            base = done
            label = f"writing {job.mcap.name}"
            report(label)

            def mcap_progress(d, t):
                check()
                if progress is not None:
                    progress(min(base + round(d / max(t, 1) * weight), total), total, label)

            written.append(export_mcap.export_mcap(job.mcap, session, scans=scans,
                                                   map_every=job.mcap_map_every,
                                                   progress=mcap_progress))

    for name, weight in steps:
        check()
        try:
            write_one(name, weight)
        except OSError as exc:
            # a failed write (disk full, no permission) must say which file
            target = str(getattr(job, name))
            if target in str(exc):
                raise
            raise type(exc)(exc.errno, f"cannot write {target}: {exc.strerror or exc}") from None
        done += weight
        report("done" if done >= total else f"{name} written")
    return written
