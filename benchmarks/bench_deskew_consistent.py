"""Deskew in the tracker and the mapper together, against neither (the lecture room).

    python benchmarks/bench_deskew_consistent.py [--logs DIR] [--cases exact,drift2,drift5] [--limit N] [--json]

Uses the simulated lecture-room runs of benchmarks/bench_pose.py (seed 7,
or ``--seed``; recorded there if missing, into ``--logs``, default
``/tmp/irmap-bench-pose``: give another directory for another seed)
and, for the heading study, a twin of ``exact`` recorded with the world's
``sensor.sweep_s`` 0 (no bending).

Part 1, per case, the pose mode ``match`` with the stage's tuning:

- ``plain``: no deskew anywhere (today's stage), each scan mapped from its stamp's pose;
- ``tracker``: the tracker deskews its points (``stage_tracker_settings(spec, deskew=True)``),
  the mapper maps each scan from its stamp's pose;
- ``both``: the tracker deskews, and every beam is mapped from its own pose
  within the sweep (the corrected stamp pose composed with the beam's pose
  relative to it under the odometry's increment, as the tracker spreads its
  points), each beam as a scan of its own;
- ``beams``: ``plain``'s poses, each beam mapped as a scan of its own from the
  stamp's pose (what mapping beam by beam changes by itself);

F1 (bayes, one-cell tolerance) and APE RMSE against the true poses. And the
``odometry`` mode's F1 (scan by scan, and deskewed beam by beam) as the ceiling.

Part 2, the matcher's heading error against a hit map made at the true
poses, from the true pose as the prior (as docs/pose.md measured it): points
and map not deskewed, both deskewed with the true motion, and the sweep-free
twin. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from irmap_gui.core.spec import PB9_01

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _mapper(spec, pose="odometry"):
    from irmap_gui.core.mapper import Mapper, MapperSettings

    return Mapper(replace(MapperSettings(), pose=pose).validate(), spec=spec)


def _rel_beam_poses(spec, increment, dt):
    from irmap_gui.core.pose import deskew

    dt = spec.scan_period_s if dt is None or not dt > 0 else dt
    return deskew.relative_beam_poses(increment, dt, spec.n_beams, min(spec.sweep_s, dt),
                                      getattr(spec, "sweep_direction", 1))


def map_beams(scans, poses, spec, deskewed: bool):
    """Each beam mapped as a scan of its own, from its pose in the sweep (or the stamp's)."""
    from irmap_gui.core.pose import se2

    mapper = _mapper(spec)
    n = spec.n_beams
    eye = np.full((n, n), np.nan)
    prev_odo, prev_t = None, None
    for scan, pose in zip(scans, poses):
        odo = np.array([scan.pose.x_cm, scan.pose.y_cm, scan.pose.theta_rad]) if scan.pose else None
        if deskewed and prev_odo is not None and odo is not None:
            rel = _rel_beam_poses(spec, se2.between(prev_odo, odo), scan.t_s - prev_t)
            beam_pose = se2.compose(np.broadcast_to(pose, (n, 3)), rel)
        else:
            beam_pose = np.repeat(np.asarray(pose, dtype=float)[None, :], n, axis=0)
        prev_odo, prev_t = odo, scan.t_s
        ranges = eye.copy()
        np.fill_diagonal(ranges, scan.ranges_cm)
        mapper.run(beam_pose, ranges)
    return mapper.grid


def track(scans, spec, start, deskew: bool):
    from irmap_gui.pipeline.offline import map_scans
    from irmap_gui.pipeline.pose_stage import PoseStage, stage_tracker_settings

    mapper = _mapper(spec, "match")
    stage = PoseStage(mapper.settings, spec, has_odometry=True,
                      tracker=stage_tracker_settings(spec, deskew=deskew), start_pose=start)
    run = map_scans(mapper, scans, stage=stage)
    return run.poses, mapper.grid


def part1(path: Path, limit):
    from irmap_gui.core.scan import Pose
    from irmap_gui.device.world import World
    from irmap_gui.pipeline.offline import load_scans, score_map, trajectory_errors, true_poses_for

    scans, replay = load_scans(path, PB9_01, pose="odometry")
    scans = [s for s in scans if s.pose is not None][:limit]
    spec = replay.spec
    world = World.load(replay.meta["world"])
    true = true_poses_for(path, scans)
    truth = [Pose(*map(float, p)) for p in true]
    cache: dict = {}

    def score(grid):
        return round(score_map(grid, world, truth, spec, 1, cache)["f1"], 4)

    def ape(poses):
        return round(trajectory_errors(poses, true)["ape_rmse_cm"], 2)

    out = {}
    odo = np.array([[s.pose.x_cm, s.pose.y_cm, s.pose.theta_rad] for s in scans])
    mapper = _mapper(spec)
    mapper.run(odo, np.array([s.ranges_cm for s in scans]))
    out["odometry scan"] = {"f1": score(mapper.grid), "ape_cm": ape(odo)}
    out["odometry beams"] = {"f1": score(map_beams(scans, odo, spec, False)), "ape_cm": ape(odo)}
    out["odometry deskewed"] = {"f1": score(map_beams(scans, odo, spec, True)), "ape_cm": ape(odo)}
    for deskew in (False, True):
        poses, grid = track(scans, spec, true[0], deskew)
        name = "tracker" if deskew else "plain"
        out[name] = {"f1": score(grid), "ape_cm": ape(poses)}
        if deskew:
            out["both"] = {"f1": score(map_beams(scans, poses, spec, True)), "ape_cm": ape(poses)}
        else:
            out["beams"] = {"f1": score(map_beams(scans, poses, spec, False)), "ape_cm": ape(poses)}
        print(path.stem, name, out[name], flush=True)
    return out


def part2(path: Path, limit, deskewed: bool):
    """Heading error (deg) of the matcher's best pose against a hit map at the true poses."""
    from irmap_gui.core.pose import se2
    from irmap_gui.core.pose.matcher import match_points
    from irmap_gui.core.pose.tracker import PoseTracker
    from irmap_gui.pipeline.offline import load_scans, true_poses_for
    from irmap_gui.pipeline.pose_stage import stage_tracker_settings

    scans, replay = load_scans(path, PB9_01, pose="odometry")
    scans = [s for s in scans if s.pose is not None][:limit]
    spec = replay.spec
    true = true_poses_for(path, scans)
    mapper = _mapper(spec, "match")
    settings = stage_tracker_settings(spec, deskew=deskewed)
    tr = PoseTracker(mapper, settings, true[0], map_scans=False)
    pts = []
    for k, s in enumerate(scans):
        if k and deskewed:
            p = tr.points(s.ranges_cm, se2.between(true[k - 1], true[k]), s.t_s - scans[k - 1].t_s)
        else:
            p = tr.points(s.ranges_cm)
        pts.append(p)
        tr.hits.add(true[k], p)
    err, lag, turn = [], [], []
    for k, s in enumerate(scans):
        if len(pts[k]) < 10:
            continue
        res = match_points(tr.hits.grid, pts[k], true[k], settings.matcher)
        d = se2.between(true[k], np.asarray(res.matched_pose, dtype=float))
        err.append(math.degrees(d[2]))
        lag.append(d[0])
        turn.append(se2.between(true[k - 1], true[k])[2] if k else 0.0)
    err, lag, turn = map(np.asarray, (err, lag, turn))
    left, right, straight = turn > 0.01, turn < -0.01, np.abs(turn) <= 0.01

    def m(a, sel=None):
        a = a if sel is None else a[sel]
        return round(float(a.mean()), 3) if len(a) else None

    return {"n": int(len(err)), "heading_mean_deg": m(err), "heading_std_deg": round(float(err.std()), 3),
            "left_turns_deg": m(err, left), "right_turns_deg": m(err, right),
            "straight_deg": m(err, straight), "straight_along_cm": m(lag, straight)}


def record_nosweep(logs: Path, seed: int = 7) -> Path:
    from irmap_gui.cli import main
    from irmap_gui.resources import world_path

    path = logs / "exact-nosweep.irlog"
    if path.is_file():
        return path
    data = json.loads(world_path("lecture_room").read_text())
    data.setdefault("sensor", {})["sweep_s"] = 0.0
    world = logs / "lecture_room-nosweep.json"
    world.write_text(json.dumps(data))
    if main(["simulate", "--world", str(world), "--log", str(path), "--seed", str(seed), "--quiet"]) != 0:
        raise SystemExit("irmap simulate failed for the sweep-free twin")
    return path


def main(argv=None) -> int:
    from bench_pose import record

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default="/tmp/irmap-bench-pose")
    ap.add_argument("--cases", default="exact,drift2,drift5,nosweep",
                    help="bench_pose.py's cases, and nosweep: exact's sweep-free twin")
    ap.add_argument("--seed", type=int, default=7, help="the simulator's seed, for logs recorded here")
    ap.add_argument("--limit", type=int, default=None, help="first N scans only")
    ap.add_argument("--skip", default="", help="part1 or part2: leave it out")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    logs = Path(args.logs)
    logs.mkdir(parents=True, exist_ok=True)
    report = {}
    if "part2" not in args.skip:
        exact = record(logs, "exact", args.seed)
        report["heading"] = {"not deskewed": part2(exact, args.limit, False),
                             "both deskewed (true motion)": part2(exact, args.limit, True),
                             "no sweep": part2(record_nosweep(logs, args.seed), args.limit, False)}
        if not args.json:
            for k, v in report["heading"].items():
                print(f"heading  {k:<28} {v}", flush=True)
    if "part1" not in args.skip:
        for case in args.cases.split(","):
            path = record_nosweep(logs, args.seed) if case == "nosweep" else record(logs, case, args.seed)
            report[case] = part1(path, args.limit)
            if not args.json:
                for k, v in report[case].items():
                    print(f"{case:<8} {k:<18} F1 {v['f1']:.4f}  APE {v['ape_cm']} cm", flush=True)
    if args.json:
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
