"""Issue 11's goals for the pose stage, judged on two seeds: the table of the closing notes, in one command.

    python benchmarks/bench_pose_goals.py [--seeds 7,11] [--json]

For each seed, records (once, as ``bench_pose.py`` does, into
``/tmp/irmap-bench-pose`` or ``/tmp/irmap-bench-pose-sN``) the lecture room
with exact odometry, 2 % / 1 deg/m and 5 % / 2 deg/m, without odometry, and
the loop ring at 2 % / 1 deg/m, maps each with ``odometry``, ``match`` and
``slam`` (``bench_pose.run_case``: F1 at one cell, evo's APE and RPE against
the true poses), and prints each goal with its figures per seed and whether
every seed meets it. ``slam``'s figures on the lecture-room goals are shown
for information: the goals name ``match``. The cost goal is ``bench_pose.py
--speed N``'s (timed apart, alternately). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_pose  # noqa: E402

RUNS = {"exact": ("odometry", "match", "slam"), "drift2": ("match", "slam"), "drift5": ("match", "slam"),
        "no_odometry": ("match",), "loop_ring": ("match", "slam")}


def goals(fig: dict) -> list[tuple[str, str, callable]]:
    """(goal, what is shown, met(seed's figures)) for the issue's goals."""
    return [
        ("exact: match within 0.005 F1 of odometry",
         lambda f: f"match {f['exact']['match']['f1']:.3f} vs odometry {f['exact']['odometry']['f1']:.3f}"
                   f" (slam {f['exact']['slam']['f1']:.3f})",
         lambda f: f["exact"]["match"]["f1"] >= f["exact"]["odometry"]["f1"] - 0.005),
        ("2 %, 1 deg/m: match F1 >= 0.97, APE <= 5 cm",
         lambda f: f"match {f['drift2']['match']['f1']:.3f}, {f['drift2']['match']['ape_rmse_cm']:.1f} cm"
                   f" (slam {f['drift2']['slam']['f1']:.3f}, {f['drift2']['slam']['ape_rmse_cm']:.1f} cm)",
         lambda f: f["drift2"]["match"]["f1"] >= 0.97 and f["drift2"]["match"]["ape_rmse_cm"] <= 5.0),
        ("5 %, 2 deg/m: match F1 >= 0.93",
         lambda f: f"match {f['drift5']['match']['f1']:.3f} (slam {f['drift5']['slam']['f1']:.3f})",
         lambda f: f["drift5"]["match"]["f1"] >= 0.93),
        ("no odometry: match F1 >= 0.85 (0.95 the goal)",
         lambda f: f"match {f['no_odometry']['match']['f1']:.3f}, {f['no_odometry']['match']['ape_rmse_cm']:.1f} cm",
         lambda f: f["no_odometry"]["match"]["f1"] >= 0.85),
        ("loop ring, 2 %, 1 deg/m: slam APE <= 10 cm",
         lambda f: f"slam {f['loop_ring']['slam']['f1']:.3f}, {f['loop_ring']['slam']['ape_rmse_cm']:.1f} cm"
                   f" (match {f['loop_ring']['match']['f1']:.3f}, {f['loop_ring']['match']['ape_rmse_cm']:.1f} cm)",
         lambda f: f["loop_ring"]["slam"]["ape_rmse_cm"] <= 10.0),
    ]


def figures(seed: int) -> dict:
    logs = Path("/tmp/irmap-bench-pose" if seed == bench_pose.SEED else f"/tmp/irmap-bench-pose-s{seed}")
    logs.mkdir(parents=True, exist_ok=True)
    out = {}
    for case, modes in RUNS.items():
        path = bench_pose.record(logs, case, seed)
        out[case] = {m: bench_pose.run_case(path, m) for m in modes}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="7,11", help="comma list of the simulator's seeds (default 7,11)")
    ap.add_argument("--json", action="store_true", help="one JSON object instead of a table")
    args = ap.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        ap.error(f"--seeds wants whole numbers separated by commas, not {args.seeds!r}")
    if not seeds:
        ap.error("--seeds: at least one seed")
    fig = {s: figures(s) for s in seeds}
    rows = []
    for name, show, met in goals(fig[seeds[0]]):
        per_seed = {s: show(fig[s]) for s in seeds}
        ok = all(met(fig[s]) for s in seeds)
        rows.append({"goal": name, "figures": per_seed, "met": ok})
    if args.json:
        print(json.dumps({"seeds": seeds, "goals": rows, "runs": fig}, indent=1))
        return 0
    for r in rows:
        print(f"{'met    ' if r['met'] else 'NOT met'}  {r['goal']}")
        for s, text in r["figures"].items():
            print(f"           seed {s}: {text}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
