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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default="/tmp/irmap-bench-deskew")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--worlds", default=",".join(WORLDS))
    ap.add_argument("--pose", default="odometry")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    logs = Path(args.logs)
    logs.mkdir(parents=True, exist_ok=True)
    report = {}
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
