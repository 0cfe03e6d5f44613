"""The matcher's pull towards the mapped side: a scan matched against the scans before it, after it, or both.

    python benchmarks/bench_matcher_frontier.py [--logs DIR] [--seed N] [--every K] [--json]

Takes ``bench_pose.py``'s lecture-room log (recorded there if missing) and its
true poses, and matches every K-th scan (the pose stage's matcher, from its
true pose, against a hit map made at the true poses) against:

- ``past``: every scan before it, the map a tracker has when the scan comes
  (without odometry the estimate falls behind the robot along corridors:
  docs/pose.md);
- ``future``: the next 200 scans only;
- ``both``: the 20 scans before and the 20 after;

and, against ``past``, with the field capped at 1 (``MatcherSettings.field_cap``)
and with the returns outside the previous scan's view dropped (closer than
r_max - 20 cm to the previous pose and 5 deg inside its field of view).
Prints the mean error of the match in the robot's frame (forward, left in
cm; heading in deg, counter-clockwise positive) and its spread. A match
pulled towards the part of the map that is there shows as a backward error
against ``past`` and a forward one against ``future``.
Asserts nothing (a benchmark: about a minute).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default=None, help="bench_pose.py's log directory")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--every", type=int, default=7, help="match every K-th scan (default 7)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    import bench_pose

    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.core.spec import PB9_01
    from irmap_gui.core.pose import se2
    from irmap_gui.core.pose.matcher import HitMap, match_points
    from irmap_gui.core.pose.tracker import PoseTracker
    from irmap_gui.pipeline.offline import load_scans, true_poses_for
    from irmap_gui.pipeline.pose_stage import stage_tracker_settings

    logs = Path(args.logs or ("/tmp/irmap-bench-pose" if args.seed == bench_pose.SEED
                              else f"/tmp/irmap-bench-pose-s{args.seed}"))
    logs.mkdir(parents=True, exist_ok=True)
    path = bench_pose.record(logs, "exact", args.seed)
    scans, _ = load_scans(path, PB9_01, pose="match")
    true = np.asarray(true_poses_for(path, scans), dtype=float)
    mapper = Mapper(replace(MapperSettings(), pose="match").validate(), spec=PB9_01)
    ts = stage_tracker_settings(mapper.spec)
    points = [PoseTracker(mapper, ts, map_scans=False).points(s.ranges_cm) for s in scans]
    half_fov = math.degrees(float(np.max(np.abs(mapper.spec.beam_angles_rad))))
    r_max = mapper.settings.r_max_cm
    n = len(scans)

    def in_view(k, P, margin_cm=20.0, margin_deg=5.0):
        rel = se2.between(true[k - 1], true[k])
        c, s = math.cos(rel[2]), math.sin(rel[2])
        qx = rel[0] + c * P[:, 0] - s * P[:, 1]
        qy = rel[1] + s * P[:, 0] + c * P[:, 1]
        keep = (np.hypot(qx, qy) < r_max - margin_cm) & (np.abs(np.degrees(np.arctan2(qy, qx))) < half_fov - margin_deg)
        return P[keep] if keep.sum() >= len(P) // 2 else P

    variants = {
        "past": (lambda k: range(0, k), ts.matcher, False),
        "future": (lambda k: range(k + 1, min(k + 201, n)), ts.matcher, False),
        "both": (lambda k: [*range(max(k - 20, 0), k), *range(k + 1, min(k + 21, n))], ts.matcher, False),
        "past, field capped at 1": (lambda k: range(0, k), replace(ts.matcher, field_cap=1.0), False),
        "past, returns in the previous view": (lambda k: range(0, k), ts.matcher, True),
    }
    report = {}
    for name, (which, ms, view) in variants.items():
        err = []
        for k in range(30, n - 30, args.every):
            hm = HitMap(mapper.settings.cell_cm, 0.0, 0.0, max_cells=4001)
            for j in which(k):
                hm.add(true[j], points[j])
            P = in_view(k, points[k]) if view else points[k]
            r = match_points(hm.grid, P, true[k], ms)
            err.append(se2.between(true[k], r.matched_pose))
        e = np.array(err)
        row = {"matches": len(e), "forward_cm": round(float(e[:, 0].mean()), 2),
               "left_cm": round(float(e[:, 1].mean()), 2),
               "heading_deg": round(float(np.degrees(e[:, 2].mean())), 2),
               "forward_std_cm": round(float(e[:, 0].std()), 2),
               "heading_std_deg": round(float(np.degrees(e[:, 2].std())), 2)}
        report[name] = row
        if not args.json:
            print(f"{name:<36} forward {row['forward_cm']:+.2f} ± {row['forward_std_cm']:.2f} cm  "
                  f"left {row['left_cm']:+.2f} cm  heading {row['heading_deg']:+.2f} ± {row['heading_std_deg']:.2f} deg"
                  f"  ({row['matches']} matches)", flush=True)
    if args.json:
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
