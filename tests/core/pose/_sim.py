"""Simulated runs for the pose tests: true poses and raw readings of the virtual PB9-01."""

from __future__ import annotations

import math

import numpy as np

from irmap_gui.core import kernels
from irmap_gui.core.mapper import Mapper
from irmap_gui.core.pose import deskew
from irmap_gui.core.spec import PB9_01
from irmap_gui.device.simulator import VirtualRobot
from irmap_gui.device.world import World


def run(world, n_scans: int, seed: int = 7):
    """(poses (N, 3), raw ranges (N, n_beams) cm with NaN = no return) along the world's path."""
    robot = VirtualRobot(world, seed=seed)
    while len(robot.scan_poses) < n_scans and not robot.path_done:
        robot.advance(0.16)
    poses = np.array([[p.x_cm, p.y_cm, p.theta_rad] for p in list(robot.scan_poses)[:n_scans]])
    rng = np.random.default_rng(seed)
    ranges = []
    for p in robot.scan_poses:
        if len(ranges) == len(poses):
            break
        mm, _ = robot.model.scan(p, rng)
        ranges.append(np.where(mm > 0, mm / 10.0, np.nan))
    return poses, np.array(ranges), robot.world


def scans_at(world: World, poses, seed: int = 3):
    """Raw readings (cm, NaN = no return) of scans taken standing still at the given poses."""
    robot = VirtualRobot(world, seed=seed, follow_path=False)
    rng = np.random.default_rng(seed)
    from irmap_gui.core.scan import Pose
    out = []
    for p in np.asarray(poses, dtype=float).reshape(-1, 3):
        mm, _ = robot.model.scan(Pose(*p), rng)
        out.append(np.where(mm > 0, mm / 10.0, np.nan))
    return np.array(out)


def build_map(poses, ranges, mapper: Mapper | None = None) -> Mapper:
    m = mapper or Mapper(spec=PB9_01)
    for p, r in zip(poses, ranges):
        m.step(tuple(p), r)
    return m


def points(mapper: Mapper, raw_cm) -> np.ndarray:
    """End points (robot frame) of a scan's corrected returns."""
    corrected, kind = mapper.classify(raw_cm)
    r = np.where(kind == kernels.BEAM_RETURN, corrected, np.nan)
    return deskew.scan_points(r, mapper.spec.beam_angles_rad, mapper.mount, mapper.spec.min_range_cm,
                              mapper.settings.r_max_cm)


def drifting_odometry(true_poses, scale: float, drift_deg_per_m: float) -> np.ndarray:
    """Odometry that reads every distance ``scale`` too long and turns ``drift`` deg per metre travelled."""
    P = np.asarray(true_poses, dtype=float)
    from irmap_gui.core.pose import se2
    out = [P[0].copy()]
    for a, b in zip(P[:-1], P[1:]):
        d = se2.between(a, b)
        ds = math.hypot(d[0], d[1])
        d2 = np.array([d[0] * (1 + scale), d[1] * (1 + scale), d[2] + math.radians(drift_deg_per_m) * ds / 100.0])
        out.append(se2.compose(out[-1], d2))
    return np.array(out)
