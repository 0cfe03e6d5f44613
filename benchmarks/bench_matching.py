"""Matching against mapping, per scan, on the same scans, in one run.

    python benchmarks/bench_matching.py [--scans N] [--repeat R] [--json]

Simulates the lecture room's path (true poses, the virtual PB9-01's raw
readings), then times, scan by scan in the same order:

- **mapping**: ``Mapper.step`` (bayes, nn), the mapper alone;
- **matching**: the tracker's matcher on the scan (points from the
  corrected readings, likelihood field of the hit map, search, refinement,
  covariance, gate), against the map as it stands before that scan;

and prints the per-scan medians and their ratio (goal: matching <= 2x
mapping, on one core). Numba compilation is done before timing. It also
tracks the run with the odometry made to drift (2 %, 1 deg/m) and prints
the APE (evo) of the odometry and of the corrected poses. Prints figures;
asserts nothing (speed depends on the machine).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "core" / "pose"))

import _sim  # noqa: E402

from irmap_gui.core.mapper import Mapper  # noqa: E402
from irmap_gui.core.pose import matcher, tracker  # noqa: E402
from irmap_gui.core.spec import PB9_01  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=635)
    ap.add_argument("--repeat", type=int, default=3, help="timing passes (the medians of all)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    poses, ranges, _ = _sim.run("lecture_room", a.scans)
    n = len(poses)
    # warm the compiled kernels
    warm = tracker.PoseTracker(Mapper(spec=PB9_01))
    for k in range(3):
        warm.step(poses[k], ranges[k])

    t_map, t_match = [], []
    for _ in range(a.repeat):
        mapper = Mapper(spec=PB9_01)
        tr = tracker.PoseTracker(Mapper(spec=PB9_01))
        for k in range(n):
            pts = tr.points(ranges[k])
            if k > 0:
                t0 = time.perf_counter()
                matcher.match_points(tr.hits.grid, pts, poses[k], tr.settings.matcher)
                t_match.append(time.perf_counter() - t0)
            tr.hits.add(poses[k], pts)
            t0 = time.perf_counter()
            mapper.step(tuple(poses[k]), ranges[k])
            t_map.append(time.perf_counter() - t0)
    m_map = float(np.median(t_map)) * 1e6
    m_match = float(np.median(t_match)) * 1e6

    odo = _sim.drifting_odometry(poses, 0.02, 1.0)
    t0 = time.perf_counter()
    corrected, steps, tr = tracker.track_run(odo, ranges, Mapper(spec=PB9_01))
    t_track = (time.perf_counter() - t0) / n * 1e6
    from irmap_gui.core.pose.trajectory_error import ape_rmse_cm, rpe_percent
    out = {
        "scans": n,
        "mapping_us_per_scan": round(m_map, 1),
        "matching_us_per_scan": round(m_match, 1),
        "ratio_matching_to_mapping": round(m_match / m_map, 2),
        "tracking_us_per_scan": round(t_track, 1),
        "ape_rmse_cm": {"odometry": round(ape_rmse_cm(odo, poses), 1),
                        "tracked": round(ape_rmse_cm(corrected, poses), 1)},
        "rpe_percent": {"odometry": round(rpe_percent(odo, poses), 2),
                        "tracked": round(rpe_percent(corrected, poses), 2)},
        "matched": tr.stats["matched"],
        "fallbacks": dict(tr.stats["fallbacks"]),
    }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
