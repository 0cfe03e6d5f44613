"""The point-to-line refinement (core/pose/surface.py) against the correlative matcher, from the true poses.

    python benchmarks/bench_surface.py [--scans N] [--seed S] [--json]

Takes the lecture room's true poses (the virtual robot, seed ``--seed``),
scans the world standing still at each (``bench_matcher_bias.py``'s scans),
and measures each estimate's error in the robot's frame (forward, left cm;
heading deg; mean ± standard deviation, and the heading's robust spread,
1.4826 × its median absolute deviation):

- **whole run**: a map (hit map and surface map) of every scan at its true
  pose, another draw of the noise; each scan matched from its true pose by
  the correlative matcher, and refined point-to-line from a prior 3 cm and
  1.5° off (random), the prior's covariance 30 cm and 10°, and from the
  correlative pose;
- **the past only**: the map of the scans before each one (every third scan
  matched from its true pose): the pull towards the mapped side, with the
  mean forward error over scans 250-280 (a stretch where it decides the
  match);
- ``predicted``: the refinement's own heading standard deviation (its
  covariance), median over the scans, against the spread it achieves.

Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

PRIOR_COV = np.diag([30.0 ** 2, 30.0 ** 2, math.radians(10.0) ** 2])


def _summary(errors) -> dict:
    e = np.asarray(errors, dtype=float)
    h = np.degrees(e[:, 2])
    return {"n": int(len(e)), "forward_cm": [round(float(e[:, 0].mean()), 2), round(float(e[:, 0].std()), 2)],
            "left_cm": [round(float(e[:, 1].mean()), 2), round(float(e[:, 1].std()), 2)],
            "heading_deg": [round(float(h.mean()), 3), round(float(h.std()), 3)],
            "heading_robust_std_deg": round(float(1.4826 * np.median(np.abs(h - np.median(h)))), 3)}


def main(argv=None) -> int:
    import bench_matcher_bias as bmb

    from irmap_gui.core.pose import se2
    from irmap_gui.core.pose.matcher import HitMap, match_points
    from irmap_gui.core.pose.surface import SurfaceMap, point_sigma_cm, refine
    from irmap_gui.core.spec import PB9_01
    from irmap_gui.resources import world_path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=450)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    def sigma(p):
        return point_sigma_cm(PB9_01, p)

    wf = world_path("lecture_room")
    poses, clean = bmb.scans(wf, False, a.scans, a.seed, 3)
    _, noisy = bmb.scans(wf, True, a.scans, a.seed, 3)
    _, noisy2 = bmb.scans(wf, True, a.scans, a.seed, 5)
    rng = np.random.default_rng(1)
    report = {}
    for name, (mp, sp) in {"noise-free": (clean, clean), "noisy": (noisy2, noisy)}.items():
        hits, surf = HitMap(), SurfaceMap()
        for p, q in zip(poses, mp):
            hits.add(p, q)
            surf.add(p, q, sigma(q))
        rows = {"correlative": [], "point-to-line from 3 cm, 1.5 deg off": [], "correlative, then point-to-line": []}
        pred = []
        for p, q in zip(poses, sp):
            if len(q) < 10:
                continue
            m = match_points(hits.grid, q, p)
            rows["correlative"].append(se2.between(p, m.matched_pose))
            off = p + np.array([rng.normal(0, 3), rng.normal(0, 3), math.radians(rng.normal(0, 1.5))])
            est, cov, _ = refine(surf, q, sigma(q), off, off, PRIOR_COV)
            rows["point-to-line from 3 cm, 1.5 deg off"].append(se2.between(p, est))
            pred.append(math.degrees(math.sqrt(cov[2, 2])))
            est2, _, _ = refine(surf, q, sigma(q), m.matched_pose, off, PRIOR_COV)
            rows["correlative, then point-to-line"].append(se2.between(p, est2))
        for k, v in rows.items():
            report[f"whole run, {name}: {k}"] = _summary(v)
        report[f"whole run, {name}: predicted heading std (median)"] = round(float(np.median(pred)), 3)
    # the past only
    hits, surf = HitMap(), SurfaceMap()
    past = {"correlative": [], "point-to-line": []}
    idx = []
    for i, (p, q, q2) in enumerate(zip(poses, noisy, noisy2)):
        if i >= 20 and i % 3 == 0 and len(q) >= 10:
            past["correlative"].append(se2.between(p, match_points(hits.grid, q, p).matched_pose))
            past["point-to-line"].append(se2.between(p, refine(surf, q, sigma(q), p, p, PRIOR_COV)[0]))
            idx.append(i)
        hits.add(p, q2)
        surf.add(p, q2, sigma(q2))
    idx = np.array(idx)
    stretch = (idx >= 250) & (idx <= 280)
    for k, v in past.items():
        s = _summary(v)
        s["forward_cm_scans_250_280"] = round(float(np.asarray(v)[stretch, 0].mean()), 2) if stretch.any() else None
        report[f"the past only, noisy: {k}"] = s
    if a.json:
        print(json.dumps(report, indent=1))
    else:
        for k, v in report.items():
            print(f"{k:<62} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
