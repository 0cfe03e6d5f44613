"""The matcher's mean error from the true pose: with and without sensor noise, in the lecture room and its mirror image.

    python benchmarks/bench_matcher_bias.py [--scans N] [--seed S] [--json]

Takes the true poses of the lecture room's path (the virtual robot, seed
``--seed``), scans the world standing still at each (no sweep), with the
PB9-01's reading noise or without it, makes a hit map of the scans at their
true poses, and matches every scan against it from its true pose (the
matcher's default settings). Prints the mean error in the robot's frame
(forward, left, cm; heading, deg, counter-clockwise positive) and its
spread, with the tracker's end points (``--beyond-max-cm D``: and the
returns up to D beyond r_max, which the mapper takes as no return), for:

- map and scans noise-free; map noise-free, scans noisy; map noisy, scans
  noise-free; both noisy (independent draws);
- both noisy in the world mirrored about a horizontal line (y -> -1000 - y,
  the path and every heading mirrored with it): a bias of the code keeps its
  sign there, one the room's geometry gives the noisy scans flips with it.

``--shift-cm 2.5`` moves the room (and its path) by 2.5 cm in x and y: the
lecture room's surfaces lie on the 5 cm grid's cell boundaries (walls on
multiples of 5 cm, 15 cm thick), shifted they lie on cell centres.

Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from irmap_gui.core.spec import PB9_01

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "core" / "pose"))


def transformed_world(path: Path, mirror: bool = False, shift_cm: float = 0.0) -> Path:
    """The lecture room mirrored about y = -500 cm and/or shifted by ``shift_cm`` in x and y, written to ``path``."""
    from irmap_gui.resources import world_path

    d = json.loads(world_path("lecture_room").read_text())

    def f(p):
        return [p[0] + shift_cm, (-1000.0 - p[1] if mirror else p[1]) + shift_cm]

    for w in d["walls"]:
        w["points"] = [f(p) for p in w["points"]]
    for b in d["boxes"]:
        if "center" in b:
            b["center"] = f(b["center"])
        if "polygon" in b:
            b["polygon"] = [f(p) for p in b["polygon"]]
        if "angle_deg" in b and mirror:
            b["angle_deg"] = -b["angle_deg"]
    d["regions"] = {k: [f(p) for p in v] for k, v in d["regions"].items()}
    sp = d["start_pose"]
    sp["x_cm"], sp["y_cm"] = f([sp["x_cm"], sp["y_cm"]])
    if mirror:
        sp["theta_deg"] = -sp["theta_deg"]
    d["path"]["waypoints"] = [f(p) for p in d["path"]["waypoints"]]
    path.write_text(json.dumps(d))
    return path


def points(mapper, raw_cm, beyond_max_cm: float = 0.0):
    """The tracker's end points of a scan; with ``beyond_max_cm``, also the returns up to that far beyond r_max."""
    from irmap_gui.core import kernels
    from irmap_gui.core.pose import deskew

    corrected, kind = mapper.classify(raw_cm)
    r_max = mapper.settings.r_max_cm
    keep = (kind == kernels.BEAM_RETURN) | ((kind == kernels.BEAM_NO_RETURN) & (corrected < r_max + beyond_max_cm))
    return deskew.scan_points(np.where(keep, corrected, np.nan), mapper.spec.beam_angles_rad, mapper.mount,
                              mapper.spec.min_range_cm, r_max + beyond_max_cm)


def scans(world_file, noise: bool, n: int, seed: int, draw_seed: int, beyond_max_cm: float = 0.0):
    """True poses along the path and the end points (robot frame) of standing scans there."""
    import _sim
    from irmap_gui.core.mapper import Mapper
    from irmap_gui.device.simulator import VirtualRobot
    from irmap_gui.device.world import World

    w = World.load(world_file)
    w.sensor["noise"] = noise
    w.sensor["sweep_s"] = 0.0
    robot = VirtualRobot(w, seed=seed)
    while len(robot.scan_poses) < n and not robot.path_done:
        robot.advance(0.16)
    poses = np.array([[p.x_cm, p.y_cm, p.theta_rad] for p in list(robot.scan_poses)[:n]])
    mapper = Mapper(spec=PB9_01)
    return poses, [points(mapper, r, beyond_max_cm) for r in _sim.scans_at(w, poses, seed=draw_seed)]


def mean_error(poses, map_pts, scan_pts) -> dict:
    from irmap_gui.core.pose import se2
    from irmap_gui.core.pose.matcher import HitMap, match_points

    hits = HitMap()
    for p, q in zip(poses, map_pts):
        hits.add(p, q)
    e = np.array([se2.between(p, match_points(hits.grid, q, p).matched_pose)
                  for p, q in zip(poses, scan_pts) if len(q) >= 10])
    return {"n": int(len(e)), "forward_cm": round(float(e[:, 0].mean()), 3), "left_cm": round(float(e[:, 1].mean()), 3),
            "heading_deg": round(math.degrees(float(e[:, 2].mean())), 3),
            "heading_std_deg": round(math.degrees(float(e[:, 2].std())), 3),
            "heading_sem_deg": round(math.degrees(float(e[:, 2].std())) / math.sqrt(len(e)), 3),
            "heading_abs_p90_deg": round(float(np.percentile(np.degrees(np.abs(e[:, 2])), 90)), 3)}


def main(argv=None) -> int:
    from irmap_gui.resources import world_path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=635)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--beyond-max-cm", type=float, default=0.0,
                    help="also match the returns whose corrected reading lies up to this far beyond r_max "
                         "(the mapper takes them as no return)")
    ap.add_argument("--shift-cm", type=float, default=0.0,
                    help="move the world by this much in x and y (2.5: its surfaces from the cell boundaries "
                         "to the cell centres)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    report = {}
    with tempfile.TemporaryDirectory() as tmp:
        lecture = (transformed_world(Path(tmp) / "shifted.json", shift_cm=a.shift_cm) if a.shift_cm
                   else world_path("lecture_room"))
        for world_name, wf in (("lecture room", lecture),
                               ("mirrored", transformed_world(Path(tmp) / "mirrored.json", True, a.shift_cm))):
            poses, clean = scans(wf, False, a.scans, a.seed, 3, a.beyond_max_cm)
            _, noisy = scans(wf, True, a.scans, a.seed, 3, a.beyond_max_cm)
            _, noisy2 = scans(wf, True, a.scans, a.seed, 5, a.beyond_max_cm)
            cases = {"both noisy": (noisy2, noisy)} if world_name == "mirrored" else {
                "noise-free": (clean, clean), "noise-free map, noisy scans": (clean, noisy),
                "noisy map, noise-free scans": (noisy, clean), "both noisy": (noisy2, noisy)}
            for name, (m, s) in cases.items():
                key = f"{world_name}: {name}"
                report[key] = mean_error(poses, m, s)
                if not a.json:
                    print(f"{key:<45} {report[key]}", flush=True)
    if a.json:
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
