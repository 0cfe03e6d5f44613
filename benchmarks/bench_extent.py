"""The sensor model behind the reading and the clamp (``MapperSettings.extent_sigma``,
``bayes_clamp_high``), on every world.

    python benchmarks/bench_extent.py [--logs DIR] [--scans N] [--seed S] [--worlds W,...]
                                      [--extents K,...] [--clamp-highs H,...] [--json]

Records (once, into ``--logs``, default ``/tmp/irmap-bench-extent``) one run a
world with ``irmap simulate --world W --log ... --seed S`` (``--scans`` 0, the
default, records the world's own number of scans), for ``office_thin``,
``corridor_doors``, ``cluttered_lab`` and ``loop_ring``; the lecture room is
the bundled ``sample_logs/lecture_room.irlog`` (the log ``irmap evaluate``
and the report score). Each log is mapped through the offline pipeline (what
``irmap evaluate`` does: odometry poses, truth seen from the true poses,
one-cell tolerance) with ``bayes``/``nn`` at every extent ``k`` (a return
traced to ``z + k sigma(z)``; 0: no cell beyond the one holding the reading)
and every upper bound of the Bayesian map's log-odds (``bayes_clamp_high``;
``octomap``: ``clamp_logodds``' 3.476, as before), and with ``direct`` and
``inverse`` (``nn``) for reference, which neither affects. Prints precision,
recall, F1 and the surface holes (``surface_free_rate``: true surface cells
the map calls free) per world and setting, then the mean of each over the
worlds. Asserts nothing: one to two minutes on one core.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from irmap_gui.core.spec import PB9_01

ROOT = Path(__file__).resolve().parents[1]
WORLDS = ("lecture_room", "office_thin", "corridor_doors", "cluttered_lab", "loop_ring")
EXTENTS = (0.0, 1.0, 2.0, 3.0)
CLAMP_HIGHS = ("octomap", "20", "50")
MEASURES = ("precision", "recall", "f1", "surface_free_rate")


def record(logs: Path, world: str, scans: int, seed: int) -> Path:
    if world == "lecture_room":
        return ROOT / "sample_logs" / "lecture_room.irlog"
    from irmap_gui.cli import main

    path = logs / f"{world}-s{seed}-n{scans}.irlog"
    if not path.is_file():
        rc = main(["simulate", "--world", world, "--log", str(path), "--seed", str(seed), "--quiet"]
                  + (["--scans", str(scans)] if scans else []))
        if rc != 0:
            raise SystemExit(f"irmap simulate failed for {world}")
    return path


def score_log(path: Path, configs) -> list[dict]:
    """Scores of one log mapped with each ``(mapping, extent, clamp high)`` of ``configs``."""
    from dataclasses import replace

    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.core.scan import Pose
    from irmap_gui.device.world import World
    from irmap_gui.pipeline.offline import load_scans, map_scans, score_map, true_poses_for

    scans, replay = load_scans(path, PB9_01, pose="odometry")
    spec = replay.spec
    world = World.load(replay.meta["world"])
    true = true_poses_for(path, scans)
    poses = [Pose(*map(float, row)) for row in true] if true is not None else [s.pose for s in scans]
    cache: dict = {}
    rows = []
    for mapping, k, high in configs:
        settings = replace(MapperSettings(), mapping=mapping, correction="nn", r_max_cm=spec.r_max_cm,
                           pose="odometry", extent_sigma=k, bayes_clamp_high=high).validate()
        mapper = Mapper(settings, spec=spec)
        map_scans(mapper, scans)
        s = score_map(mapper.grid, world, poses, spec, 1, cache)
        rows.append({"mapping": mapping, "extent_sigma": k, "bayes_clamp_high": high, "scans": len(scans),
                     **{m: round(float(s[m]), 4) for m in MEASURES}})
    return rows


def _label(r) -> str:
    if r["mapping"] != "bayes":
        return r["mapping"]
    high = r["bayes_clamp_high"]
    return f"bayes k={r['extent_sigma']:g} high={'octomap' if high is None else f'{high:g}'}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default="/tmp/irmap-bench-extent", help="where the simulated logs are kept")
    ap.add_argument("--scans", type=int, default=0, help="scans a simulated run (default 0: the world's own)")
    ap.add_argument("--seed", type=int, default=1, help="simulator seed (default 1)")
    ap.add_argument("--worlds", default=",".join(WORLDS), help="comma list of " + ", ".join(WORLDS))
    ap.add_argument("--extents", default=",".join(f"{k:g}" for k in EXTENTS),
                    help="comma list of extents k (sigma)")
    ap.add_argument("--clamp-highs", default=",".join(CLAMP_HIGHS),
                    help="comma list of the Bayesian map's upper log-odds bounds ('octomap': 3.476)")
    ap.add_argument("--json", action="store_true", help="one JSON object instead of a table")
    args = ap.parse_args(argv)
    logs = Path(args.logs)
    logs.mkdir(parents=True, exist_ok=True)
    extents = [float(v) for v in args.extents.split(",")]
    highs = [None if v == "octomap" else float(v) for v in args.clamp_highs.split(",")]
    configs = ([("bayes", k, h) for h in highs for k in extents]
               + [("direct", 2.0, None), ("inverse", 2.0, None)])
    report = {}
    for world in args.worlds.split(","):
        report[world] = score_log(record(logs, world, args.scans, args.seed), configs)
        if not args.json:
            for r in report[world]:
                print(f"{world:<15} {_label(r):<26} " + "  ".join(f"{m} {r[m]:.4f}" for m in MEASURES),
                      flush=True)
    mean = []
    for i, (mapping, k, high) in enumerate(configs):
        rows = [report[w][i] for w in report]
        mean.append({"mapping": mapping, "extent_sigma": k, "bayes_clamp_high": high,
                     **{m: round(sum(r[m] for r in rows) / len(rows), 4) for m in MEASURES}})
    report["mean"] = mean
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print()
    print("| world | setting | precision | recall | F1 | surface holes |")
    print("|---|---|---|---|---|---|")
    for world, rows in report.items():
        for r in rows:
            print(f"| {world} | {_label(r)} | " + " | ".join(f"{r[m]:.3f}" for m in MEASURES) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
