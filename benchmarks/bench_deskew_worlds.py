"""``MapperSettings.deskew`` on every bundled world: F1 of each mapping with and without.

    python benchmarks/bench_deskew_worlds.py [--logs DIR] [--seed S] [--worlds W,...] [--json]

Records (once, into ``--logs``, default ``/tmp/irmap-bench-deskew``) each
world's standard run as ``irmap paper`` does (``record_path_run``, exact
odometry, seed 1, the world's own scan count; the lecture room is its bundled
log), then scores ``irmap evaluate LOG --mapping all --correction nn
--deskew on|off --json`` (one-cell tolerance, truth seen from the true
poses). Prints one row a world and mapping: F1, precision and recall off and
on, and the change in F1. Asserts nothing; the figures are in
``docs/mapping.md`` ("Deskew").

``--origin`` asks instead what the sensor origin's own motion over a sweep
adds (the mapper turns each beam's direction but traces it from the origin at
the stamp): ``bayes`` maps with every beam mapped as a scan of its own (as
``bench_thin_walls.py --deskew`` does), from the stamp's position turned to
the beam's heading, and from the beam's whole interpolated pose (position and
heading; the mount's 12 cm offset swings with a turn, and the robot drives on).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORLDS = ("lecture_room", "office_thin", "corridor_doors", "cluttered_lab", "loop_ring")
MAPPINGS = ("bayes", "direct", "inverse")


def record(logs: Path, world: str, seed: int) -> Path:
    if world == "lecture_room":
        return ROOT / "sample_logs" / "lecture_room.irlog"
    from irmap_gui.commands.simulate import record_path_run
    from irmap_gui.device.world import World

    path = logs / f"{world}-s{seed}.irlog"
    if not path.is_file():
        w = World.load(world)
        record_path_run(path, w, w.scans or 635, seed=seed, truth_for=path)
    return path


def evaluate(log: Path, deskew: bool, pose: str) -> dict:
    from irmap_gui.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(["evaluate", str(log), "--mapping", "all", "--correction", "nn", "--pose", pose,
                   "--deskew", "on" if deskew else "off", "--json", "--quiet"])
    if rc != 0:
        raise SystemExit(f"irmap evaluate failed on {log}")
    res = json.loads(out.getvalue())["results"]
    return {r["mapping"]: {k: float(r[k]) for k in ("f1", "precision", "recall")} for r in res}


def beam_by_beam(log: Path, origin: bool) -> dict:
    """F1 / precision / recall of ``bayes`` mapped beam by beam (``--origin``)."""
    import numpy as np

    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.core.pose import deskew
    from irmap_gui.core.scan import Pose
    from irmap_gui.device.world import World
    from irmap_gui.pipeline.offline import load_scans, score_map, true_poses_for
    from irmap_gui.core.spec import PB9_01

    scans, replay = load_scans(log, PB9_01, pose="odometry")
    spec, world = replay.spec, World.load(replay.meta["world"])
    true = [Pose(*map(float, p)) for p in true_poses_for(log, scans)]
    mapper = Mapper(MapperSettings(correction="nn", r_max_cm=spec.r_max_cm, pose="odometry").validate(),
                    spec=spec)
    posed = [s for s in scans if s.pose is not None]
    t = np.array([s.t_s for s in posed])
    P = np.array([[s.pose.x_cm, s.pose.y_cm, s.pose.theta_rad] for s in posed])
    along = deskew.PoseInterpolator(t, P)
    n = spec.n_beams
    eye = np.full((n, n), np.nan)
    for k, scan in enumerate(posed):
        period = t[k] - t[k - 1] if k else spec.scan_period_s
        times = deskew.beam_times(t[k], n, min(spec.sweep_s, period), 1)
        poses = deskew.beam_poses(along, times) if k else np.repeat(P[:1], n, axis=0)
        if not origin:
            poses[:, :2] = P[k, :2]
        ranges = eye.copy()
        np.fill_diagonal(ranges, scan.ranges_cm)
        mapper.run(poses, ranges, times)
    got = score_map(mapper.grid, world, true, spec, 1, {})
    return {k: float(got[k]) for k in ("f1", "precision", "recall")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default="/tmp/irmap-bench-deskew")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--worlds", default=",".join(WORLDS))
    ap.add_argument("--pose", default="odometry")
    ap.add_argument("--origin", action="store_true", help="measure the origin's motion over a sweep instead")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    logs = Path(args.logs)
    logs.mkdir(parents=True, exist_ok=True)
    report = {}
    if args.origin:
        if not args.json:
            print("| world | bayes, beam by beam: heading only | whole pose (origin moves too) | Δ F1 |")
            print("|---|---|---|---|")
        for w in args.worlds.split(","):
            log = record(logs, w, args.seed)
            a, b = beam_by_beam(log, False), beam_by_beam(log, True)
            report[w] = {"heading": a, "pose": b}
            if not args.json:
                print(f"| {w} | {a['f1']:.3f} | {b['f1']:.3f} | {b['f1'] - a['f1']:+.3f} |", flush=True)
        if args.json:
            print(json.dumps(report, indent=1))
        return 0
    if not args.json:
        print("| world | mapping | F1 off → on | Δ F1 | precision off → on | recall off → on |")
        print("|---|---|---|---|---|---|")
    for w in args.worlds.split(","):
        log = record(logs, w, args.seed)
        off, on = evaluate(log, False, args.pose), evaluate(log, True, args.pose)
        report[w] = {m: {"off": off[m], "on": on[m]} for m in MAPPINGS}
        if not args.json:
            for m in MAPPINGS:
                a, b = off[m], on[m]
                print(f"| {w} | {m} | {a['f1']:.3f} → {b['f1']:.3f} | {b['f1'] - a['f1']:+.3f} | "
                      f"{a['precision']:.3f} → {b['precision']:.3f} | {a['recall']:.3f} → {b['recall']:.3f} |",
                      flush=True)
    if args.json:
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
