"""Offline batch runs: a recorded log through the mapper, and its map scored.

Qt-free and print-free: the commands (``irmap evaluate``, ``irmap replay``)
and the paper report call these and show progress through the callbacks they
pass. The log goes through the same decoder, scan assembler and mapper as
live data, and through the pose stage (:mod:`irmap_gui.pipeline.pose_stage`:
``MapperSettings.pose``) that the live pipeline uses; the ground truth is the
world rasterised on the map's own grid, and what a noise-free scanner would
have seen from the run's true poses (``RUN.truth.npz`` ``scan_poses``) where
they are known, else from the log's poses (the measures are defined in
``docs/evaluation.md``).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from irmap_gui.errors import UserError


def open_replay(path, spec, progress: Callable[[int, int], object] | None = None,
                **source_options):
    """A :class:`~irmap_gui.store.replay.Replay` of a log file (or the reader of a
    CARMEN log, ROS 2 bag or MCAP file: ``source_options`` of
    :func:`~irmap_gui.pipeline.sources.open_log_source`).

    Parameters
    ----------
    progress : callable(done_bytes, total_bytes), optional
        Called as the log is read.
    """
    from irmap_gui.pipeline.sources import open_log_source

    return open_log_source(path, spec, progress=progress, **source_options)


def load_scans(path, spec, progress: Callable[[int, int], object] | None = None, *,
               pose: str = "odometry", **source_options):
    """The scans of a log to map, through the live decoding path.

    Parameters
    ----------
    path : str or Path
    spec : SensorSpec
    progress : callable(done_bytes, total_bytes), optional
        Called as the log is read.
    pose : str
        ``MapperSettings.pose`` of every map to be made. ``odometry`` keeps
        only the scans that have an odometry pose; ``auto`` does too when the
        log has any, else (and for ``match``, ``slam``) every scan is kept:
        the pose stage gives them their poses.

    Returns
    -------
    scans : list of Scan
    replay : Replay

    Raises
    ------
    UserError
        The file is missing or holds no scans, or (``odometry``) no scan with
        an odometry pose.
    """
    p = Path(path)
    if not p.exists():
        raise UserError(f"{path}: no such log file")
    replay = open_replay(p, spec, progress, **source_options)
    every = list(replay.iter_scans())
    scans = [s for s in every if s.pose is not None]
    if pose in ("match", "slam") or (pose == "auto" and not scans):
        scans = every
    if not scans:
        raise UserError(f"{path}: the log holds no scans with odometry poses to map"
                        + (" (with --pose match the scans are mapped without odometry)" if every else ""))
    return scans, replay


def truth_path_for(log_path) -> Path:
    """Where a log's true poses are kept: ``RUN.truth.npz`` beside ``RUN.irlog``."""
    p = Path(log_path)
    return p.with_name(p.stem + ".truth.npz")


def true_poses_for(log_path, scans) -> np.ndarray | None:
    """The true pose ``(x_cm, y_cm, theta_rad)`` of each of ``scans``, or None.

    Read from the ``scan_poses`` of ``RUN.truth.npz`` beside the log
    (``irmap simulate --log`` writes it), paired by sequence number. None when
    there is no such file, it holds no ``scan_poses``, or a scan has no true pose.

    Raises
    ------
    UserError
        The file exists but cannot be read (the message names it).
    """
    from irmap_gui.device.truth import GroundTruth
    from irmap_gui.errors import FormatError

    tp = truth_path_for(log_path)
    if not tp.is_file():
        return None
    try:
        table = GroundTruth.load(tp).scan_poses
    except (FormatError, OSError, ValueError) as exc:
        raise UserError(f"{tp}: cannot read the true poses: {exc}") from None
    if table is None or len(table) == 0:
        return None
    by_seq = {}
    for row in table:
        by_seq.setdefault(int(row[0]), row[2:5])
    try:
        return np.array([by_seq[int(s.seq)] for s in scans], dtype=float).reshape(-1, 3)
    except KeyError:
        return None


def has_odometry(scans) -> bool:
    """Whether any scan carries an odometry pose (what ``auto`` resolves by)."""
    return any(s.pose is not None for s in scans)


class Trajectory:
    """``[t_s, x_cm, y_cm, theta_rad]`` rows in a growing float array: 32 bytes a scan."""

    def __init__(self):
        self._rows = array("d")

    def append(self, scan) -> None:
        p = scan.pose
        self._rows.extend((scan.t_s, p.x_cm, p.y_cm, p.theta_rad))

    def __len__(self) -> int:
        return len(self._rows) // 4

    def to_array(self) -> np.ndarray:
        """(N, 4) float64 copy, as sessions store it."""
        return np.frombuffer(self._rows, dtype=np.float64).reshape(-1, 4).copy()


@dataclass
class MappedRun:
    """What :func:`map_scans` did.

    Attributes
    ----------
    mapper : Mapper
        The mapper, stepped through the scans (its ``grid`` is the map).
    mapped : list of Scan
        The scans mapped, in order, with the poses they were mapped at (the
        pose stage and ``slam``'s re-map need them).
    trajectory : Trajectory
        ``[t_s, x_cm, y_cm, theta_rad]`` of the scans mapped (those with a
        pose), in order, compactly.
    without_pose : int
        Scans skipped for want of a pose.
    stage : PoseStage or None
        The pose stage the scans went through (its stats and trajectories).
    poses : (N, 3) ndarray
        The pose each mapped scan was mapped at (corrected, or optimised for
        ``slam``), in the order of ``mapped``.
    """

    mapper: object
    mapped: list = field(default_factory=list)
    trajectory: Trajectory = field(default_factory=Trajectory)
    without_pose: int = 0
    stage: object = None
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def trajectory_array(self) -> np.ndarray:
        return self.trajectory.to_array()


def map_scans(mapper, scans, progress: Callable[[int], object] | None = None, *,
              stage=None, start_pose=None, keep_scans: bool = True) -> MappedRun:
    """Step ``mapper`` through ``scans`` after the pose stage; scans without a pose are counted, not mapped.

    Parameters
    ----------
    mapper : Mapper
    scans : iterable of Scan
    progress : callable(done), optional
        Called after each scan with the number of scans gone through.
    stage : PoseStage, optional
        Default a new one for ``mapper.settings`` (``pose``), ``auto``
        resolved by whether the scans have odometry (which lists them first).
        ``odometry`` is a pass-through: the map is the one the poses as
        recorded give. For ``slam``, after the run the stage optimises the
        trajectory and the mapper re-maps every scan at its optimised pose.
    start_pose : (3,) array_like, optional
        The first scan's pose for a stage made here, where it has no odometry.
    keep_scans : bool
        Keep the mapped scans in ``mapped``; without it only the compact
        ``trajectory`` is kept (about 32 bytes a scan instead of ~1.2 kB),
        unless the pose stage is on (``slam`` re-maps them).
    """
    if stage is None:
        from irmap_gui.pipeline.pose_stage import PoseStage

        pose = getattr(getattr(mapper, "settings", None), "pose", "odometry")
        if pose == "auto":
            scans = list(scans)
        stage = PoseStage(mapper.settings, mapper.spec, has_odometry=pose != "auto" or has_odometry(scans),
                          start_pose=start_pose)
    run = MappedRun(mapper, stage=stage)
    poses = array("d")
    for k, scan in enumerate(scans):
        scan, _ = stage.correct(scan, mapper)
        if scan.pose is None:
            run.without_pose += 1
        else:
            mapper.step(scan.pose, scan.ranges_cm, scan.t_s)
            if keep_scans or stage.active:
                run.mapped.append(scan)
            poses.extend((scan.pose.x_cm, scan.pose.y_cm, scan.pose.theta_rad))
            run.trajectory.append(scan)
        if progress is not None:
            progress(k + 1)
    run.poses = np.frombuffer(poses, dtype=np.float64).reshape(-1, 3).copy()
    if stage.resolved_pose == "slam" and run.mapped:
        run.poses = remap(mapper, run.mapped, stage.optimise())
    return run


def remap(mapper, scans, poses) -> np.ndarray:
    """Map ``scans`` again from an empty grid at ``poses`` (N, 3): a pose graph's answer."""
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    if len(P) != len(scans):
        raise ValueError(f"remap: {len(P)} poses for {len(scans)} scans")
    mapper.reset()
    for scan, p in zip(scans, P):
        mapper.step((float(p[0]), float(p[1]), float(p[2])), scan.ranges_cm, scan.t_s)
    return P


def trajectory_errors(estimate, truth) -> dict:
    """``ape_rmse_cm`` and ``rpe_percent`` (evo, docs/pose.md) of ``estimate`` against ``truth``; None without truth."""
    if truth is None or len(truth) == 0 or estimate is None or len(estimate) != len(truth):
        return {"ape_rmse_cm": None, "rpe_percent": None}
    from irmap_gui.core.pose.trajectory_error import ape_rmse_cm, rpe_percent

    ape = ape_rmse_cm(estimate, truth)
    rpe = rpe_percent(estimate, truth)
    return {"ape_rmse_cm": None if ape is None or not math.isfinite(ape) else float(ape),
            "rpe_percent": None if rpe is None or not math.isfinite(rpe) else float(rpe)}


def truth_for(grid, world, poses, spec, truth_cache: dict | None = None):
    """The world's :class:`~irmap_gui.device.world.GroundTruth` on ``grid``'s frame.

    ``truth_cache`` (a dict kept by the caller) spares rasterising the world
    again for every map made on the same frame.
    """
    from irmap_gui.device.world import ground_truth

    H, W = grid.log_odds.shape
    key = (H, W, grid.cell_cm, grid.x0_cm, grid.y0_cm)
    truth = truth_cache.get(key) if truth_cache is not None else None
    if truth is None:
        truth = ground_truth(world, poses, H, W, grid.cell_cm, grid.x0_cm, grid.y0_cm, spec)
        if truth_cache is not None:
            truth_cache[key] = truth
    return truth


def score_map(grid, world, poses, spec, tolerance_cells: int = 1, truth_cache=None) -> dict:
    """Scores of a mapped grid (``Mapper.grid``) against a world, overall and per region."""
    from irmap_gui.core.evaluate import evaluate_map  # scipy.ndimage: not at start-up

    truth = truth_for(grid, world, poses, spec, truth_cache)
    prob = grid.probability()
    result = evaluate_map(prob, truth.occupied, truth.observable, free_truth=truth.free,
                          known=truth.visible, tolerance_cells=tolerance_cells)
    regions = {}
    for name, mask in truth.regions.items():
        if name == "interior":
            continue
        p_in = prob.copy()
        p_in[~mask] = math.nan  # cells outside the region are not counted
        regions[name] = evaluate_map(p_in, truth.occupied, truth.observable & mask,
                                     free_truth=truth.free, known=truth.visible & mask,
                                     tolerance_cells=tolerance_cells)
    result["regions"] = regions
    return result


def error_map(grid, truth, tolerance_cells: int = 1):
    """(H, W, 3) uint8 picture of where ``grid``'s map is right and wrong (docs/evaluation.md)."""
    from irmap_gui.core.evaluate import error_map_rgb

    return error_map_rgb(grid.probability(), truth.occupied, truth.observable, truth.free,
                         tolerance_cells)
