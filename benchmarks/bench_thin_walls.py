"""Where the maps go wrong on thin walls: false positives and misses classified, with pictures.

    python benchmarks/bench_thin_walls.py [--logs DIR] [--seed S] [--scans N] [--worlds W,...]
                                          [--png DIR] [--json]
    python benchmarks/bench_thin_walls.py --deskew [--logs DIR] [--seed S] [--worlds W,...] [--json]

Records (once, into ``--logs``, default ``/tmp/irmap-bench-thin``) one standard
run a world with ``irmap simulate --world W --seed S`` (``--scans`` 0 = the
world's own count), maps it with ``bayes``, ``direct`` and ``inverse``
(``nn``, the mapper's defaults, odometry poses) through the offline pipeline
and scores it as ``irmap evaluate`` does (truth seen from the true poses,
one-cell tolerance). Every false-positive cell (classed occupied, no true
surface within the tolerance) is put in one class, the first that fits:

- ``outside``: outside the world's ``interior`` (behind an outer wall);
- ``behind``: inside, but no noise-free beam of the run crosses it (behind a
  partition or obstacle, seen from nowhere);
- ``glass`` / ``pillars``: inside the world's ``glass_door`` / ``pillars``
  region;
- ``in view``: in the area the run's beams cross (free space it saw).

and, across classes, by its distance to the nearest true surface (2 cells,
3, 4 or more), by whether any reading ended in it (the ``direct`` map's
occupied cells are exactly the cells where a corrected reading ended), and by
how many beams updated it (``counts`` <= 3: seen a few times only). Misses
(observable cells with no classed-occupied cell within the tolerance) are
split into ``holes`` (the cell itself classed free), ``unknown`` and the
rest, and by region. ``--png DIR`` writes one picture a world and mapping
(``DIR/WORLD-MAPPING.png``, 3 pixels a cell, row 0 on top): black correct
occupied, red false positive in view, magenta behind/outside, orange glass
or pillars, blue missed, white free, grey unknown. Asserts nothing.

``--deskew`` measures per-beam poses within a sweep instead (``bayes``/``nn``,
F1 / precision / recall per world): ``scan`` maps every beam of a scan from
the pose at its time stamp, as the mapper does; ``beam`` maps each beam as a
scan of its own from the same pose (so that the next two differ by the poses
alone: a beam then reads the map after the beams before it, not the map
before the scan); ``deskewed`` maps each beam alone from the robot's pose at
its own moment of the sweep (``core/pose/deskew``: beam times from the
sensor's ``sweep_s``, poses interpolated along the odometry of the scans'
stamps); ``no sweep`` maps, as ``scan``, a run of the same seed recorded with
the world's ``sweep_s`` 0 (no bending: the ceiling a deskew can reach). The
lecture room is left out (its bundled log has no sweep-free twin).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from irmap_gui.core.spec import PB9_01

ROOT = Path(__file__).resolve().parents[1]
WORLDS = ("office_thin", "cluttered_lab", "corridor_doors", "loop_ring", "lecture_room")
MAPPINGS = ("bayes", "direct", "inverse")
FP_CLASSES = ("outside", "behind", "glass", "pillars", "in_view")


def record(logs: Path, world: str, scans: int, seed: int, sweep: bool = True) -> Path:
    if world == "lecture_room":
        return ROOT / "sample_logs" / "lecture_room.irlog"
    from irmap_gui.cli import main

    tag = f"{world}-s{seed}" + (f"-n{scans}" if scans else "") + ("" if sweep else "-nosweep")
    path = logs / f"{tag}.irlog"
    if not path.is_file():
        argv = ["simulate", "--world", _world_file(world, logs) if not sweep else world, "--log", str(path),
                "--seed", str(seed), "--quiet"]
        if scans:
            argv += ["--scans", str(scans)]
        if main(argv) != 0:
            raise SystemExit(f"irmap simulate failed for {world}")
    return path


def _world_file(world: str, logs: Path) -> str:
    """A copy of a bundled world with the sweep turned off (every beam from the stamp's pose)."""
    from irmap_gui.resources import world_path

    data = json.loads(world_path(world).read_text())
    data.setdefault("sensor", {})["sweep_s"] = 0.0
    out = logs / f"{world}-nosweep.json"
    out.write_text(json.dumps(data))
    return str(out)


def load_run(path: Path):
    """(scans, spec, world, true poses) of a log, as ``irmap evaluate`` reads them."""
    from irmap_gui.core.scan import Pose
    from irmap_gui.device.world import World
    from irmap_gui.pipeline.offline import load_scans, true_poses_for

    scans, replay = load_scans(path, PB9_01, pose="odometry")
    world = World.load(replay.meta["world"])
    true = true_poses_for(path, scans)
    poses = [Pose(*map(float, row)) for row in true] if true is not None else [s.pose for s in scans]
    return scans, replay.spec, world, poses


def map_log(scans, spec, **overrides):
    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.pipeline.offline import map_scans

    settings = replace(MapperSettings(), correction="nn", r_max_cm=spec.r_max_cm, pose="odometry",
                       **overrides).validate()
    mapper = Mapper(settings, spec=spec)
    map_scans(mapper, scans, keep_scans=False)
    return mapper.grid


def classify(grid, truth, ends, tol: int = 1) -> dict:
    """Counts of false positives and misses by class (module docstring)."""
    from irmap_gui.core.evaluate import P_FREE, P_OCCUPIED, dilate
    from scipy import ndimage

    p = grid.probability()
    occ = np.isfinite(p) & (p >= P_OCCUPIED)
    free = np.isfinite(p) & (p <= P_FREE)
    fp = occ & ~dilate(truth.occupied, tol)
    missed = truth.observable & ~dilate(occ, tol)
    regions = truth.regions
    inside = regions.get("interior", np.ones_like(occ))
    cls = {}
    left = fp.copy()
    for name, mask in (("outside", ~inside), ("behind", ~truth.visible),
                       ("glass", regions.get("glass_door", np.zeros_like(occ))),
                       ("pillars", regions.get("pillars", np.zeros_like(occ))),
                       ("in_view", np.ones_like(occ))):
        m = left & mask
        cls[name] = m
        left &= ~m
    # Chebyshev distance to the nearest true surface cell
    dist = ndimage.distance_transform_cdt(~truth.occupied, metric="chessboard")
    counts = grid.counts
    out = {
        "n_occupied": int(occ.sum()), "n_fp": int(fp.sum()), "n_observable": int(truth.observable.sum()),
        "n_missed": int(missed.sum()),
        "fp": {k: int(v.sum()) for k, v in cls.items()},
        "fp_dist": {"2": int((fp & (dist == 2)).sum()), "3": int((fp & (dist == 3)).sum()),
                    ">=4": int((fp & (dist >= 4)).sum())},
        "fp_with_reading": int((fp & ends).sum()),
        "fp_seen_le3": int((fp & (counts <= 3)).sum()),
        "missed": {"holes": int((missed & free).sum()), "unknown": int((missed & ~free & ~occ).sum()),
                   "glass": int((missed & regions.get("glass_door", np.zeros_like(occ))).sum()),
                   "pillars": int((missed & regions.get("pillars", np.zeros_like(occ))).sum())},
        "surface_holes": int((truth.observable & free).sum()),
    }
    return out, cls, missed, occ, free


def picture(path: Path, occ, free, cls, missed, scale: int = 3) -> None:
    from irmap_gui.core.render import save_png

    img = np.full(occ.shape + (3,), 150, np.uint8)
    img[free] = (255, 255, 255)
    img[occ] = (20, 20, 20)
    img[cls["in_view"]] = (220, 30, 30)
    img[cls["behind"] | cls["outside"]] = (200, 0, 200)
    img[cls["glass"] | cls["pillars"]] = (255, 150, 0)
    img[missed] = (40, 110, 255)
    # crop to what the run touched, with a margin
    rows = np.flatnonzero((occ | free).any(axis=1))
    cols = np.flatnonzero((occ | free).any(axis=0))
    if len(rows) and len(cols):
        img = img[max(rows[0] - 4, 0):rows[-1] + 5, max(cols[0] - 4, 0):cols[-1] + 5]
    save_png(path, np.repeat(np.repeat(img, scale, axis=0), scale, axis=1))


def study(path: Path, png_dir: Path | None, world_name: str, mapping_overrides=None) -> dict:
    from irmap_gui.pipeline.offline import score_map, truth_for

    scans, spec, world, poses = load_run(path)
    cache: dict = {}
    grids = {m: map_log(scans, spec, mapping=m, **(mapping_overrides or {}).get(m, {})) for m in MAPPINGS}
    direct = grids["direct"].probability()
    ends = np.isfinite(direct) & (direct >= 0.65)  # direct marks every end point for good
    result = {}
    for m, grid in grids.items():
        s = score_map(grid, world, poses, spec, 1, cache)
        truth = truth_for(grid, world, poses, spec, cache)
        counts, cls, missed, occ, free = classify(grid, truth, ends)
        result[m] = {"precision": round(s["precision"], 4), "recall": round(s["recall"], 4),
                     "f1": round(s["f1"], 4), "surface_free_rate": round(s["surface_free_rate"], 4), **counts}
        if png_dir is not None:
            picture(png_dir / f"{world_name}-{m}.png", occ, free, cls, missed)
    return result


def map_beam_by_beam(scans, spec, deskewed: bool, mapping: str = "bayes"):
    """A map with each beam mapped as a scan of its own (module docstring, ``--deskew``)."""
    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.core.pose import deskew

    settings = replace(MapperSettings(), mapping=mapping, correction="nn", r_max_cm=spec.r_max_cm,
                       pose="odometry").validate()
    mapper = Mapper(settings, spec=spec)
    scans = [s for s in scans if s.pose is not None]
    t = np.array([s.t_s for s in scans])
    poses = np.array([[s.pose.x_cm, s.pose.y_cm, s.pose.theta_rad] for s in scans])
    along = deskew.PoseInterpolator(t, poses)
    n = spec.n_beams
    eye = np.full((n, n), np.nan)
    for k, scan in enumerate(scans):
        if deskewed:
            period = t[k] - t[k - 1] if k else 0.16
            times = deskew.beam_times(t[k], n, min(spec.sweep_s, period), getattr(spec, "sweep_direction", 1))
            beam_pose = deskew.beam_poses(along, times)
        else:
            beam_pose = np.repeat(poses[k][None, :], n, axis=0)
        ranges = eye.copy()
        np.fill_diagonal(ranges, scan.ranges_cm)
        mapper.run(beam_pose, ranges)
    return mapper.grid


def deskew_study(logs: Path, worlds, seed: int) -> dict:
    from irmap_gui.pipeline.offline import score_map

    out = {}
    for w in worlds:
        if w == "lecture_room":
            continue
        rows = {}
        scans, spec, world, poses = load_run(record(logs, w, 0, seed))
        scans0, spec0, world0, poses0 = load_run(record(logs, w, 0, seed, sweep=False))
        cache: dict = {}
        for m in MAPPINGS:
            grids = {"scan": map_log(scans, spec, mapping=m)}
            if m == "bayes":
                grids["beam"] = map_beam_by_beam(scans, spec, False, m)
            grids["deskewed"] = map_beam_by_beam(scans, spec, True, m)
            for name, g in grids.items():
                rows[f"{m} {name}"] = score_map(g, world, poses, spec, 1, cache)
            rows[f"{m} no sweep"] = score_map(map_log(scans0, spec0, mapping=m), world0, poses0, spec0, 1, {})
        out[w] = {k: {m: round(float(v[m]), 4) for m in ("precision", "recall", "f1", "surface_free_rate")}
                  for k, v in rows.items()}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default="/tmp/irmap-bench-thin")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scans", type=int, default=0, help="scans a run (default 0: the world's own)")
    ap.add_argument("--worlds", default=",".join(WORLDS))
    ap.add_argument("--png", default=None, help="write pictures into this directory")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--deskew", action="store_true", help="measure per-beam poses within a sweep instead")
    args = ap.parse_args(argv)
    logs = Path(args.logs)
    logs.mkdir(parents=True, exist_ok=True)
    if args.deskew:
        report = deskew_study(logs, args.worlds.split(","), args.seed)
        if args.json:
            print(json.dumps(report, indent=1))
            return 0
        print("| world | mapping, poses | F1 | precision | recall | holes |")
        print("|---|---|---|---|---|---|")
        for w, rows in report.items():
            for name, r in rows.items():
                print(f"| {w} | {name} | {r['f1']:.3f} | {r['precision']:.3f} | {r['recall']:.3f} | "
                      f"{r['surface_free_rate']:.3f} |")
        return 0
    png = Path(args.png) if args.png else None
    if png is not None:
        png.mkdir(parents=True, exist_ok=True)
    report = {}
    for w in args.worlds.split(","):
        report[w] = study(record(logs, w, args.scans, args.seed), png, w)
        if not args.json:
            for m, r in report[w].items():
                fp = " ".join(f"{k} {v}" for k, v in r["fp"].items())
                dist = " ".join(f"d{k} {v}" for k, v in r["fp_dist"].items())
                ms = " ".join(f"{k} {v}" for k, v in r["missed"].items())
                print(f"{w:<15} {m:<8} P {r['precision']:.3f} R {r['recall']:.3f} F1 {r['f1']:.3f} "
                      f"holes {r['surface_free_rate']:.3f} | occ {r['n_occupied']} FP {r['n_fp']}: {fp} | {dist} | "
                      f"with reading {r['fp_with_reading']} seen<=3 {r['fp_seen_le3']} | missed {r['n_missed']}: {ms}",
                      flush=True)
    if args.json:
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
