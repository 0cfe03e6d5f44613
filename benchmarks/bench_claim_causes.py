"""Why claim 2 (bayes over direct) and bayes >= inverse fail where they fail: the cells, and their causes.

    python benchmarks/bench_claim_causes.py [--logs DIR] [--seed S] [--scans N] [--worlds W,...] [--json]
    python benchmarks/bench_claim_causes.py --candidates [--local-rules] [--logs DIR] [--seed S]
                                            [--scans N] [--worlds W,...] [--json]
    python benchmarks/bench_claim_causes.py --thresholds [--seed S] [--worlds W,...]
    python benchmarks/bench_claim_causes.py --log RUN.irlog      (one log, e.g. recorded without the sweep)

Records (once, into ``--logs``, default ``/tmp/irmap-bench-extent``, the logs
``bench_extent.py`` keeps) each world's standard run with ``irmap simulate
--world W --seed S``; the lecture room is its bundled log. Each run is mapped
as ``irmap paper`` maps it (``nn``, every scan from the stamp's pose, deskew
off, odometry poses, the mapper's other defaults) with ``bayes``, ``direct``
and ``inverse`` and scored as ``irmap evaluate`` does (one-cell tolerance).

Per world it prints:

- the scores, claim 2's margins, and the *headroom* ``1 - F1(direct)``: the
  largest F1 lead any map could have over the direct map;
- the F1 each map would have with its misses recalled (its precision kept),
  i.e. how much of the gap is recall;
- the misses (observable cells with no classed-occupied cell within one
  cell) of each map: ``holes`` (the cell classed free) or ``unknown``, by
  region, and by how the run saw them: ``grazing`` (the best noise-free view
  of the cell is at more than 60 deg from the surface normal), ``far`` (never
  seen nearer than 200 cm), ``few`` (hit by 3 noise-free beams or fewer);
- for every observable cell, the mapped beams (corrected readings, the
  Bayesian map's traced cells, ``Mapper.beam_cells``) that end in it and that
  pass it, each pass put in one class: ``overshoot`` (the noise-free ray
  from the stamp's pose ends in or before the cell: the reading went
  through the surface: noise, corrector error or the sweep's bend) or
  ``true pass`` (the noise-free ray goes on past the cell: the cell is only
  partly filled, and the beam really crosses its free part), the latter by
  its angle to the nearest surface (``< 15 deg``: grazing along it; else
  cutting a corner or a gap) and by range (``near``: under 100 cm, where a
  pass is worth -1.6 to -3.5 in log-odds in eq. 12, against about +2.3 for
  a hit). The figures are means per cell over the Bayesian map's misses
  (holes; unknown; those the direct map recalls; those the inverse map
  recalls) and over the observable cells it keeps occupied, and its missed
  holes are counted by their dominant kind of pass;
- the misses that the direct or the inverse map recalls, by region; the
  false positives of each map (outside the interior, behind a wall, in
  view); and the share of the run's returns beyond 2 m (the direct map's
  speckle grows with the range).

``--candidates`` maps every world with each candidate change of the
mapper's settings (eq. 10's ``alpha``, eq. 9's ``R_max``, the no-return
rule, the extent behind the reading, the clamp; :data:`CANDIDATES`) and
prints the Bayesian map's scores, its holes, claim 2's F1 and precision
leads over the direct map and its F1 lead over the inverse map, per world.
``--thresholds`` scores the default maps with the evaluation's occupied
threshold (p >= 0.65) moved for every map alike. ``--local-rules`` adds
maps made in Python (:func:`map_local_rule`) that
combine one scan's beams in a cell otherwise than by adding them (``sum``,
the mapper's, reproduces the kernel's map to the third decimal). The
direct and inverse maps are always the mapper's defaults. Asserts nothing;
the breakdown takes about a minute on one core, ``--candidates`` half a
minute, ``--local-rules`` some three more.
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
from bench_thin_walls import load_run  # noqa: E402  (the same reading as irmap evaluate's)

ROOT = Path(__file__).resolve().parents[1]
WORLDS = ("lecture_room", "office_thin", "corridor_doors", "cluttered_lab", "loop_ring")
MAPPINGS = ("bayes", "direct", "inverse")
GRAZING_COS = math.cos(math.radians(60.0))
NEAR_CM = 100.0


def record(logs: Path, world: str, seed: int, scans: int = 0) -> Path:
    if world == "lecture_room":
        return ROOT / "sample_logs" / "lecture_room.irlog"
    from irmap_gui.cli import main

    path = logs / f"{world}-s{seed}-n{scans}.irlog"
    if not path.is_file():
        argv = ["simulate", "--world", world, "--log", str(path), "--seed", str(seed), "--quiet"]
        if main(argv + (["--scans", str(scans)] if scans else [])) != 0:
            raise SystemExit(f"irmap simulate failed for {world}")
    return path


def make_mapper(scans, spec, **overrides):
    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.pipeline.offline import map_scans

    base = {"correction": "nn", "r_max_cm": spec.r_max_cm, "pose": "odometry", "deskew": False}
    settings = replace(MapperSettings(), **{**base, **overrides}).validate()
    mapper = Mapper(settings, spec=spec)
    map_scans(mapper, scans, keep_scans=False)
    return mapper


def f1(p, r):
    return 2 * p * r / (p + r) if p + r > 0 else 0.0


def seen_geometry(world, poses, spec, truth, shape, cell_cm, x0, y0):
    """Per cell: noise-free hits, nearest hit range, best |cos incidence| (the truth's beams)."""
    from irmap_gui.device.world import beam_directions, cast_rays, sensor_pose

    n_hit = np.zeros(shape, np.int32)
    r_min = np.full(shape, np.inf)
    cos_best = np.zeros(shape)
    for pose in poses:
        sx, sy, sh = sensor_pose(pose, spec)
        segs, gl = world.segments_with_plate(sx, sy, sh, None)
        dirs = beam_directions(sh, spec)
        h = cast_rays((sx, sy), dirs, segs, gl)
        d = h.distance_cm
        ok = (d >= spec.min_range_cm) & (d <= spec.max_range_cm)
        into = d[ok] + 1e-3
        col = np.floor((sx + dirs[ok, 0] * into - x0) / cell_cm + 0.5).astype(int)
        row = np.floor((y0 - (sy + dirs[ok, 1] * into)) / cell_cm + 0.5).astype(int)
        inb = (row >= 0) & (row < shape[0]) & (col >= 0) & (col < shape[1])
        row, col, dd, cc = row[inb], col[inb], d[ok][inb], h.cos_incidence[ok][inb]
        np.add.at(n_hit, (row, col), 1)
        np.minimum.at(r_min, (row, col), dd)
        np.maximum.at(cos_best, (row, col), cc)
    return n_hit, r_min, cos_best


def nearest_segment_dir(world, shape, cell_cm, x0, y0, cells):
    """Unit direction of the world segment nearest each of ``cells`` (rows, cols)."""
    rows, cols = cells
    px = x0 + cell_cm * cols
    py = y0 - cell_cm * rows
    seg = world.segments
    a, b = seg[:, :2], seg[:, 2:]
    e = b - a
    L2 = np.maximum((e ** 2).sum(1), 1e-12)
    out = np.zeros((len(rows), 2))
    for i in range(0, len(rows), 2000):
        P = np.stack([px[i:i + 2000], py[i:i + 2000]], 1)
        t = np.clip(((P[:, None, :] - a[None]) * e[None]).sum(2) / L2[None], 0, 1)
        q = a[None] + t[..., None] * e[None]
        k = np.argmin(((P[:, None, :] - q) ** 2).sum(2), axis=1)
        out[i:i + 2000] = e[k] / np.sqrt(L2[k])[:, None]
    return out


def beam_passes(mapper, scans, world, spec, target):
    """Per target cell: readings ending there, and passes by class (module docstring)."""
    from irmap_gui.device.world import beam_directions, cast_rays, sensor_pose

    g = mapper.grid
    idx = -np.ones(target.shape, np.int64)
    tr, tc = np.nonzero(target)
    idx[tr, tc] = np.arange(len(tr))
    seg_dir = nearest_segment_dir(world, target.shape, g.cell_cm, g.x0_cm, g.y0_cm, (tr, tc))
    keys = ("end", "overshoot", "true_graze", "true_cut", "near_overshoot", "near_true")
    acc = {k: np.zeros(len(tr)) for k in keys}
    a, b, c = mapper._sigma
    for s in scans:
        corrected, kind = mapper.classify(np.asarray(s.ranges_cm))
        sx, sy, sh = sensor_pose(s.pose, spec)
        segs, gl = world.segments_with_plate(sx, sy, sh, None)
        dirs = beam_directions(sh, spec)
        true_d = cast_rays((sx, sy), dirs, segs, gl).distance_cm
        for j in range(len(corrected)):
            z = corrected[j]
            if not np.isfinite(z) or z >= mapper.settings.r_max_cm:
                continue
            rows, cols, rs = mapper.beam_cells(s.pose, j, float(z))
            ok = (rows >= 0) & (rows < target.shape[0]) & (cols >= 0) & (cols < target.shape[1])
            rows, cols, rs = rows[ok], cols[ok], rs[ok]
            k = idx[rows, cols]
            hit = k >= 0
            if not hit.any():
                continue
            ex = sx + dirs[j, 0] * z
            ey = sy + dirs[j, 1] * z
            erow = int(math.floor((g.y0_cm - ey) / g.cell_cm + 0.5))
            ecol = int(math.floor((ex - g.x0_cm) / g.cell_cm + 0.5))
            for kk, rr, cc, r in zip(k[hit], rows[hit], cols[hit], rs[hit]):
                if rr == erow and cc == ecol:
                    acc["end"][kk] += 1
                    continue
                if r >= z:
                    continue  # behind the reading: the model's fringe, evidence for
                near = r < NEAR_CM
                if true_d[j] <= r + g.cell_cm * 0.5:
                    acc["overshoot"][kk] += 1
                    acc["near_overshoot"][kk] += near
                else:
                    ang = abs(dirs[j, 0] * seg_dir[kk, 1] - dirs[j, 1] * seg_dir[kk, 0])  # sin of angle to surface
                    acc["true_graze" if ang < math.sin(math.radians(15)) else "true_cut"][kk] += 1
                    acc["near_true"][kk] += near
    full = {}
    for k, v in acc.items():
        m = np.zeros(target.shape)
        m[tr, tc] = v
        full[k] = m
    return full


def study(world_name: str, path: Path) -> dict:
    from irmap_gui.core.evaluate import P_FREE, P_OCCUPIED, dilate
    from irmap_gui.pipeline.offline import score_map, truth_for

    scans, spec, world, poses = load_run(path)
    mappers = {m: make_mapper(scans, spec, mapping=m) for m in MAPPINGS}
    cache: dict = {}
    out = {"world": world_name, "scans": len(scans), "maps": {}}
    g = mappers["bayes"].grid
    truth = truth_for(g, world, poses, spec, cache)
    n_hit, r_min, cos_best = seen_geometry(world, poses, spec, truth, g.log_odds.shape, g.cell_cm,
                                           g.x0_cm, g.y0_cm)
    obs = truth.observable
    grazing = obs & (cos_best < GRAZING_COS)
    far = obs & (r_min > 200.0)
    few = obs & (n_hit <= 3)
    regions = {k: v for k, v in truth.regions.items() if k != "interior"}
    masks = {}
    for m, mp in mappers.items():
        grid = mp.grid
        s = score_map(grid, world, poses, spec, 1, cache)
        t = truth_for(grid, world, poses, spec, cache)
        assert t.observable.shape == obs.shape and grid.x0_cm == g.x0_cm, "maps on one frame"
        p = grid.probability()
        occ = np.isfinite(p) & (p >= P_OCCUPIED)
        free = np.isfinite(p) & (p <= P_FREE)
        missed = obs & ~dilate(occ, 1)
        fp = occ & ~dilate(t.occupied, 1)
        masks[m] = (occ, free, missed)
        inside = t.regions.get("interior", np.ones_like(occ))
        out["maps"][m] = {
            "precision": round(s["precision"], 4), "recall": round(s["recall"], 4), "f1": round(s["f1"], 4),
            "f1_all_recalled": round(f1(s["precision"], 1.0), 4),
            "n_observable": int(obs.sum()), "n_missed": int(missed.sum()),
            "missed_holes": int((missed & free).sum()), "missed_unknown": int((missed & ~free).sum()),
            "missed_grazing": int((missed & grazing).sum()), "missed_far": int((missed & far).sum()),
            "missed_few": int((missed & few).sum()),
            "missed_by_region": {k: int((missed & v).sum()) for k, v in regions.items() if (missed & v).any()},
            "n_occupied": int(occ.sum()), "n_fp": int(fp.sum()),
            "fp_outside": int((fp & ~inside).sum()), "fp_unseen": int((fp & inside & ~t.visible).sum()),
            "fp_in_view": int((fp & inside & t.visible).sum()),
        }
    z, kind = mappers["bayes"].classify(np.stack([np.asarray(sc.ranges_cm) for sc in scans]))
    z = z[np.isfinite(z) & (z < mappers["bayes"].settings.r_max_cm)]
    out["returns"] = {"n": int(z.size), "median_cm": round(float(np.median(z)), 1),
                      "share_over_200cm": round(float(np.mean(z > 200.0)), 3)}
    b, d, i = (out["maps"][k] for k in MAPPINGS)
    out["claim2"] = {"gain_f1": round(b["f1"] - d["f1"], 4), "gain_precision": round(b["precision"] - d["precision"], 4),
                     "headroom": round(1 - d["f1"], 4),
                     "f1_bayes_with_direct_recall": round(f1(b["precision"], d["recall"]), 4)}
    out["bayes_vs_inverse"] = {"gain_f1": round(b["f1"] - i["f1"], 4),
                               "f1_bayes_with_inverse_recall": round(f1(b["precision"], i["recall"]), 4)}
    # the beams at the observable cells, on the Bayesian map's frame
    passes = beam_passes(mappers["bayes"], scans, world, spec, obs)
    occ_b, free_b, missed_b = masks["bayes"]
    occ_i, free_i, missed_i = masks["inverse"]
    occ_d, free_d, missed_d = masks["direct"]
    groups = {"missed, hole": missed_b & free_b, "missed, unknown": missed_b & ~free_b,
              "missed, recalled by direct": missed_b & ~missed_d,
              "missed, recalled by inverse": missed_b & ~missed_i,
              "kept occupied": obs & occ_b}
    out["beams"] = {}
    for name, mask in groups.items():
        n = int(mask.sum())
        out["beams"][name] = {"cells": n, **{k: round(float(v[mask].mean()), 2) if n else 0.0
                                             for k, v in passes.items()}}
    # the holes by their dominant cause
    hole = missed_b & free_b
    over = passes["overshoot"]
    true_p = passes["true_graze"] + passes["true_cut"]
    out["holes_by_cause"] = {
        "true passes dominate (partly filled cell)": int((hole & (true_p > over)).sum()),
        "  of which grazing (< 15 deg)": int((hole & (true_p > over) & (passes["true_graze"] >= passes["true_cut"])).sum()),
        "overshoots dominate (reading through the surface)": int((hole & (over >= true_p) & (over > 0)).sum()),
        "no pass (freed by the extent of neighbours only)": int((hole & (over == 0) & (true_p == 0)).sum()),
    }
    out["misses_by_region_excess"] = {
        "over direct": {k: int((missed_b & ~missed_d & v).sum()) for k, v in regions.items()
                        if (missed_b & ~missed_d & v).any()},
        "over inverse": {k: int((missed_b & ~missed_i & v).sum()) for k, v in regions.items()
                         if (missed_b & ~missed_i & v).any()}}
    hole_regions = {k: int((hole & v).sum()) for k, v in regions.items() if (hole & v).any()}
    out["holes_by_region"] = hole_regions
    return out


def map_local_rule(scans, spec, rule: str):
    """The Bayesian map made in Python, one scan's beams combined in a cell by ``rule``.

    ``sum`` is the mapper's (every beam's log-ratio added: reproduces the
    kernel's map); ``hit_wins``: a cell to which any beam of the scan gives a
    ratio above 1 takes only those beams' evidence in that scan (OctoMap's
    "a hit wins over a miss" within one scan, the ``inverse`` map's rule);
    ``mean``: a cell takes the mean of its beams' log-ratios (each scan
    counts once per cell). Eqs. 8-12 per beam and eq. 7 between scans are
    unchanged. Slow (pure Python): some 10 s a world.
    """
    from irmap_gui.core.sensor_model import ray_likelihood_ratios

    mp = make_mapper([], spec, mapping="bayes")  # the geometry only: beam_cells on the initial grid
    g = mp.grid
    L = np.zeros(g.log_odds.shape)
    lo, hi = mp.settings.clamp_logodds[0], mp.settings.bayes_clamp_high
    r_max, alpha = mp.settings.r_max_cm, mp.settings.alpha
    for s in scans:
        z_all, _ = mp.classify(np.asarray(s.ranges_cm))
        pos, neg, n = {}, {}, {}
        P = 1.0 / (1.0 + np.exp(-L))  # the map before the scan
        for j, z in enumerate(z_all):
            if not np.isfinite(z) or z >= r_max:
                continue  # no_return = skip
            rows, cols, r = mp.beam_cells(s.pose, j, float(z))
            if len(r) == 0:
                continue
            ratio = ray_likelihood_ratios(r, z, P[rows, cols], alpha, r_max, mp._sigma)
            with np.errstate(divide="ignore"):
                lr = np.clip(np.log(ratio), -745.0, 745.0)
            for a, b, v in zip(rows.tolist(), cols.tolist(), lr.tolist()):
                side = pos if v > 0 else neg
                side[(a, b)] = side.get((a, b), 0.0) + v
                n[(a, b)] = n.get((a, b), 0) + 1
        for k in n:
            if rule == "sum":
                ev = pos.get(k, 0.0) + neg.get(k, 0.0)
            elif rule == "hit_wins":
                ev = pos[k] if k in pos else neg[k]
            else:
                ev = (pos.get(k, 0.0) + neg.get(k, 0.0)) / n[k]
            L[k] = min(max(L[k] + ev, lo), hi)
    g.log_odds[...] = L
    return g


CANDIDATES = (("default", {}), ("alpha 0.05", {"alpha": 0.05}), ("alpha 0.02", {"alpha": 0.02}),
              ("alpha 0.2", {"alpha": 0.2}), ("r_max 250", {"r_max_cm": 250.0}),
              ("r_max 330", {"r_max_cm": 330.0}), ("no_return pass", {"no_return": "pass"}),
              ("extent 0", {"extent_sigma": 0.0}), ("clamp high octomap", {"bayes_clamp_high": None}))
LOCAL_RULES = ("sum", "hit_wins", "mean")


def candidates(worlds, logs, seed, rules: bool, n_scans: int = 0) -> list:
    """Claim 2's margins and bayes - inverse per world for each candidate (module docstring)."""
    from irmap_gui.pipeline.offline import score_map

    rows = []
    for w in worlds:
        scans, spec, world, poses = load_run(record(logs, w, seed, n_scans))
        cache: dict = {}
        ref = {m: score_map(make_mapper(scans, spec, mapping=m).grid, world, poses, spec, 1, cache)
               for m in ("direct", "inverse")}
        grids = [(label, lambda ch=ch: make_mapper(scans, spec, mapping="bayes", **ch).grid)
                 for label, ch in CANDIDATES]
        if rules:
            grids += [(f"local map: {r}", lambda r=r: map_local_rule(scans, spec, r)) for r in LOCAL_RULES]
        for label, make in grids:
            s = score_map(make(), world, poses, spec, 1, cache)
            rows.append({"world": w, "candidate": label, "precision": round(s["precision"], 4),
                         "recall": round(s["recall"], 4), "f1": round(s["f1"], 4),
                         "holes": round(s["surface_free_rate"], 4),
                         "gain_f1_direct": round(s["f1"] - ref["direct"]["f1"], 4),
                         "gain_p_direct": round(s["precision"] - ref["direct"]["precision"], 4),
                         "gain_f1_inverse": round(s["f1"] - ref["inverse"]["f1"], 4)})
    return rows


THRESHOLDS = (0.55, 0.6, 0.65, 0.75, 0.9)


def thresholds(worlds, logs, seed, n_scans: int = 0) -> list:
    """Claim 2's F1 lead and bayes - inverse with the occupied threshold moved for every map."""
    from irmap_gui.core.evaluate import evaluate_map
    from irmap_gui.pipeline.offline import truth_for

    rows = []
    for w in worlds:
        scans, spec, world, poses = load_run(record(logs, w, seed, n_scans))
        cache: dict = {}
        grids = {m: make_mapper(scans, spec, mapping=m).grid for m in MAPPINGS}
        for th in THRESHOLDS:
            f1s = {}
            for m, g in grids.items():
                t = truth_for(g, world, poses, spec, cache)
                f1s[m] = evaluate_map(g.probability(), t.occupied, t.observable, free_truth=t.free,
                                      known=t.visible, tolerance_cells=1, p_occupied=th)["f1"]
            rows.append({"world": w, "p_occupied": th, "f1_bayes": round(f1s["bayes"], 4),
                         "gain_f1_direct": round(f1s["bayes"] - f1s["direct"], 4),
                         "gain_f1_inverse": round(f1s["bayes"] - f1s["inverse"], 4)})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default="/tmp/irmap-bench-extent")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scans", type=int, default=0, help="scans a simulated run (default 0: the world's own)")
    ap.add_argument("--worlds", default=",".join(WORLDS))
    ap.add_argument("--candidates", action="store_true", help="score the candidate changes instead")
    ap.add_argument("--local-rules", action="store_true",
                    help="with --candidates, also the Python-made maps with other local-map rules (slow)")
    ap.add_argument("--log", help="study this one log (e.g. a run recorded without the sweep) instead")
    ap.add_argument("--thresholds", action="store_true",
                    help="move the scoring's occupied threshold for every map instead")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    logs = Path(args.logs)
    logs.mkdir(parents=True, exist_ok=True)
    worlds = args.worlds.split(",")
    if args.thresholds:
        rows = thresholds(worlds, logs, args.seed, args.scans)
        for r in rows:
            print(json.dumps(r) if args.json else
                  f"{r['world']:<15} p_occupied {r['p_occupied']:.2f}: bayes F1 {r['f1_bayes']:.3f},"
                  f" over direct {r['gain_f1_direct']:+.3f}, over inverse {r['gain_f1_inverse']:+.4f}")
        return 0
    if args.candidates:
        rows = candidates(worlds, logs, args.seed, args.local_rules, args.scans)
        if args.json:
            print(json.dumps(rows, indent=1))
            return 0
        print("| world | candidate | P / R / F1 | holes | claim 2: F1 / precision over direct | bayes - inverse |")
        print("|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['world']} | {r['candidate']} | {r['precision']:.3f} / {r['recall']:.3f} / {r['f1']:.3f}"
                  f" | {r['holes']:.3f} | {r['gain_f1_direct']:+.3f} / {r['gain_p_direct']:+.3f}"
                  f" | {r['gain_f1_inverse']:+.4f} |")
        return 0
    if args.log:
        report = [study(Path(args.log).stem, Path(args.log))]
    else:
        report = [study(w, record(logs, w, args.seed, args.scans)) for w in worlds]
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    for r in report:
        print(f"== {r['world']} ({r['scans']} scans; returns: {r['returns']})")
        for m, v in r["maps"].items():
            print(f"  {m:<8} P {v['precision']:.3f} R {v['recall']:.3f} F1 {v['f1']:.3f}"
                  f" | missed {v['n_missed']}/{v['n_observable']} (holes {v['missed_holes']},"
                  f" unknown {v['missed_unknown']}; grazing {v['missed_grazing']}, far {v['missed_far']},"
                  f" few {v['missed_few']}) {v['missed_by_region']}"
                  f" | FP {v['n_fp']}/{v['n_occupied']} (outside {v['fp_outside']}, unseen {v['fp_unseen']},"
                  f" in view {v['fp_in_view']})")
        print("  claim 2:", r["claim2"], " bayes - inverse:", r["bayes_vs_inverse"])
        for name, v in r["beams"].items():
            print(f"  beams per cell, {name}: {v}")
        print("  bayes missed holes by cause:", r["holes_by_cause"])
        print("  bayes missed holes by region:", r["holes_by_region"])
        print("  bayes misses that the other map recalls, by region:", r["misses_by_region_excess"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
