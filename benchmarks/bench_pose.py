"""The pose stage against the issue's goals, on simulated logs with measured drift.

    python benchmarks/bench_pose.py [--logs DIR] [--seed N] [--cases NAME,...] [--modes M,...] [--json]
                                    [--adaptive JSON]
    python benchmarks/bench_pose.py --speed N [--cases NAME,...]

Records (once, into ``--logs``, default ``/tmp/irmap-bench-pose``, or
``/tmp/irmap-bench-pose-sN`` for another seed) with
``irmap simulate --log ... --seed 7`` (``--seed``: a second look, since one
seed's figures move by a few hundredths with any change of tuning):

- ``exact``: the lecture room, exact odometry;
- ``drift2``: 2 % long, 1 deg/m (``--odom-scale 0.02 --odom-drift 1``);
- ``drift5``: 5 % long, 2 deg/m;
- ``no_odometry``: ``exact`` with every ``$ODO`` line dropped;
- ``loop_ring``: the ``loop_ring`` world, 2 % and 1 deg/m;

then maps each with every pose mode through the offline pipeline (bayes,
nn: what ``irmap evaluate LOG --pose MODE`` does) and prints F1 (one-cell
tolerance, truth seen from the true poses), APE RMSE and RPE (evo) against
the true poses, and the CPU time per scan of the whole run (pose stage and
mapping, numba compiled beforehand) next to mapping with odometry on the
same log (the ratio). ``--adaptive '{}'`` tracks with the adaptive fusion
(``core/pose/fusion.py``, the JSON's keys overriding ``AdaptiveSettings``)
instead of the stage's fixed one. Prints
figures; asserts nothing (a benchmark, not a test: about ten minutes).

``--speed N`` times instead: per case, mapping with ``odometry`` and with
``match`` one after the other, N times, on the same log (CPU time per scan
of the whole run), and prints the median ratio and its range.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from irmap_gui.core.spec import PB9_01

CASES = {
    "exact": ("lecture_room", []),
    "drift2": ("lecture_room", ["--odom-scale", "0.02", "--odom-drift", "1"]),
    "drift5": ("lecture_room", ["--odom-scale", "0.05", "--odom-drift", "2"]),
    "no_odometry": ("lecture_room", None),
    "loop_ring": ("loop_ring", ["--odom-scale", "0.02", "--odom-drift", "1"]),
}
MODES = ("odometry", "match", "slam")


SEED = 7
#: ``--tracker JSON``: fields of the stage's TrackerSettings to override (``matcher``: a dict of MatcherSettings').
TRACKER_OVERRIDES: dict = {}


def record(logs: Path, case: str, seed: int = SEED) -> Path:
    from irmap_gui.cli import main

    world, extra = CASES[case]
    path = logs / f"{case}.irlog"
    if path.is_file():
        return path
    if extra is None:  # the exact run without its odometry
        src = record(logs, "exact", seed)
        path.write_text("".join(line for line in src.read_text().splitlines(keepends=True)
                                if "$ODO" not in line))
        (logs / f"{case}.truth.npz").write_bytes((logs / "exact.truth.npz").read_bytes())
        return path
    rc = main(["simulate", "--world", world, "--log", str(path), "--seed", str(seed), "--quiet", *extra])
    if rc != 0:
        raise SystemExit(f"irmap simulate failed for {case}")
    return path


def run_case(path: Path, mode: str, limit: int | None = None, adaptive: dict | None = None) -> dict:
    from dataclasses import replace

    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.core.scan import Pose
    from irmap_gui.device.world import World
    from irmap_gui.pipeline.offline import (load_scans, map_scans, score_map, trajectory_errors,
                                            true_poses_for)

    scans, replay = load_scans(path, PB9_01, pose=mode)
    scans = scans[:limit]
    world = World.load(replay.meta["world"])
    true = true_poses_for(path, scans)
    settings = replace(MapperSettings(), pose=mode).validate()
    mapper = Mapper(settings, spec=PB9_01)
    # CPU time of this process: the wall clock of a shared machine measures the neighbours
    t0 = time.process_time()
    stage = None
    if adaptive is not None or TRACKER_OVERRIDES:
        from irmap_gui.core.pose.fusion import AdaptiveSettings
        from irmap_gui.pipeline.offline import has_odometry
        from irmap_gui.pipeline.pose_stage import PoseStage, stage_tracker_settings

        tracker = stage_tracker_settings(mapper.spec)
        if adaptive is not None:
            tracker = replace(tracker, adaptive=AdaptiveSettings(**adaptive))
        if TRACKER_OVERRIDES:
            over = dict(TRACKER_OVERRIDES)
            m = over.pop("matcher", None)
            if isinstance(over.get("velocity_filter"), dict):
                from irmap_gui.core.pose.motion import VelocitySettings
                over["velocity_filter"] = VelocitySettings(**over["velocity_filter"])
            tracker = replace(tracker, **over)
            if m:
                tracker = replace(tracker, matcher=replace(tracker.matcher, **m))
        stage = PoseStage(settings, mapper.spec, has_odometry=has_odometry(scans), tracker=tracker,
                          start_pose=true[0])
    run = map_scans(mapper, scans, stage=stage, start_pose=true[0])
    seconds = time.process_time() - t0
    by_seq = {s.seq: row for s, row in zip(scans, true)}
    mapped_true = [by_seq[s.seq] for s in run.mapped]
    scores = score_map(mapper.grid, world, [Pose(*map(float, p)) for p in true], PB9_01)
    st = run.stage.stats.as_dict()
    return {"mode": mode, "scans": len(run.mapped), "f1": round(scores["f1"], 4),
            **{k: (None if v is None else round(v, 2))
               for k, v in trajectory_errors(run.poses, mapped_true).items()},
            "ms_per_scan": round(1000 * seconds / max(len(scans), 1), 3),
            "matched": st["matched"], "skipped": st.get("skipped", 0), "fallbacks": st["fallbacks"], "mean_score": st["mean_score"],
            "loop_closures": st["loop_closures"]}


def speed(logs: Path, cases, reps: int, seed: int, as_json: bool) -> int:
    """Mapping with ``match`` against mapping with ``odometry`` per scan, timed alternately (CPU time).

    The machine's load changes from one run to the next: only a ratio of
    runs made one after the other, on the same readings, means anything.
    """
    import statistics

    report = {}
    for case in cases:
        path = record(logs, case, seed)
        # without odometry the odometry mode maps nothing: time it on the same readings with their odometry
        base = record(logs, "exact", seed) if case == "no_odometry" else path
        odo, match = [], []
        for _ in range(reps):
            odo.append(run_case(base, "odometry")["ms_per_scan"])
            match.append(run_case(path, "match")["ms_per_scan"])
        ratios = [m / o for m, o in zip(match, odo)]
        row = {"odometry_ms_per_scan": statistics.median(odo), "match_ms_per_scan": statistics.median(match),
               "ratio_median": round(statistics.median(ratios), 2),
               "ratio_range": [round(min(ratios), 2), round(max(ratios), 2)], "runs": reps}
        report[case] = row
        if not as_json:
            print(f"{case:<12} odometry {row['odometry_ms_per_scan']:.3f} ms/scan  match {row['match_ms_per_scan']:.3f} "
                  f"ms/scan  ratio {row['ratio_median']}x (runs {row['ratio_range'][0]}-{row['ratio_range'][1]}x, "
                  f"{reps} pairs)", flush=True)
    if as_json:
        print(json.dumps(report, indent=1))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default=None, help="where the simulated logs are kept")
    ap.add_argument("--seed", type=int, default=SEED, help=f"the simulator's seed (default {SEED})")
    ap.add_argument("--cases", default=",".join(CASES), help="comma list of " + ", ".join(CASES))
    ap.add_argument("--modes", default=",".join(MODES), help="comma list of " + ", ".join(MODES))
    ap.add_argument("--json", action="store_true", help="one JSON object instead of a table")
    ap.add_argument("--adaptive", default=None, metavar="JSON",
                    help="track with the adaptive fusion, these AdaptiveSettings ('{}': its defaults)")
    ap.add_argument("--tracker", default=None, metavar="JSON",
                    help="override fields of the stage's TrackerSettings, e.g. '{\"surface\": true}'")
    ap.add_argument("--speed", type=int, default=0, metavar="N",
                    help="instead: time odometry and match alternately N times per case, same log, "
                         "and print the CPU-time ratio (no_odometry is timed against exact's odometry)")
    args = ap.parse_args(argv)
    if args.tracker:
        TRACKER_OVERRIDES.update(json.loads(args.tracker))
    adaptive = None if args.adaptive is None else json.loads(args.adaptive)
    logs = Path(args.logs or ("/tmp/irmap-bench-pose" if args.seed == SEED
                              else f"/tmp/irmap-bench-pose-s{args.seed}"))
    logs.mkdir(parents=True, exist_ok=True)
    report = {}
    warm = record(logs, "exact", args.seed)  # numba compilation and caches, before any timing
    run_case(warm, "match", limit=20)
    if args.speed > 0:
        return speed(logs, args.cases.split(","), args.speed, args.seed, args.json)
    for case in args.cases.split(","):
        path = record(logs, case, args.seed)
        rows = []
        for mode in args.modes.split(","):
            if mode == "odometry" and case == "no_odometry":
                continue
            rows.append(run_case(path, mode, adaptive=adaptive))
            if not args.json:
                r = rows[-1]
                print(f"{case:<12} {mode:<9} F1 {r['f1']:.4f}  APE {r['ape_rmse_cm']} cm  "
                      f"RPE {r['rpe_percent']} %  {r['ms_per_scan']:.2f} ms/scan  "
                      f"matched {r['matched']}/{r['scans']} skipped {r['skipped']} {r['fallbacks']} closures {r['loop_closures']}",
                      flush=True)
        base = next((r["ms_per_scan"] for r in rows if r["mode"] == "odometry"), None)
        for r in rows:
            r["cost_ratio"] = None if not base else round(r["ms_per_scan"] / base, 2)
        if base and not args.json:
            print(f"{case:<12} cost per scan vs odometry: "
                  + ", ".join(f"{r['mode']} {r['cost_ratio']}x" for r in rows), flush=True)
        report[case] = rows
    if args.json:
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
