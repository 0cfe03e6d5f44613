"""``irmap evaluate``: map a log and score the map against its world's ground truth.

The log is replayed through the same decoder, assembler and mapper as live
data, and the map scored against the world's ground truth, by
:mod:`irmap_gui.pipeline.offline`; this module parses the options and prints.
The measures are defined in ``docs/evaluation.md``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from irmap_gui.commands.log_options import add_log_options, source_options
from irmap_gui.commands.outputs import add_overwrite_argument, check_output_file
from irmap_gui.commands.progress import Progress
from irmap_gui.commands.sensor_option import sensor_from_args
from irmap_gui.core.settings import CORRECTIONS, MAPPINGS, POSES
from irmap_gui.core.spec import PB9_01
from irmap_gui.errors import EXIT_OK, UserError
from irmap_gui.jsonable import dumps
_SCORES = ("precision", "recall", "f1", "free_accuracy", "coverage", "surface_free_rate")


def _choices(text: str, allowed: tuple[str, ...], option: str) -> list[str]:
    if text == "all":
        return list(allowed)
    items = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in allowed]
    if bad or not items:
        raise UserError(f"{option}: {', '.join(bad) or repr(text)} is not one of "
                        f"{', '.join(allowed)} (or 'all', or a comma list)")
    return list(dict.fromkeys(items))


def pose_choice(text: str) -> str:
    """``--pose``'s type: one of :data:`~irmap_gui.core.settings.POSES`, else a clear error."""
    import argparse

    if text not in POSES:
        raise argparse.ArgumentTypeError(f"{text!r} is not one of {', '.join(POSES)}")
    return text


def add_pose_argument(p) -> None:
    """``--pose auto|odometry|match|slam`` (replay, evaluate, paper)."""
    p.add_argument("--pose", type=pose_choice, default="auto", metavar="|".join(POSES),
                   help="where each scan's pose comes from: odometry as recorded, scan-to-map "
                        "matching, or matching and loop closure (slam); auto (default) = odometry "
                        "when the log has it, else match (docs/pose.md)")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="score the map of a log against its world's ground truth",
        description="Replay LOG through the mapper and score the map against the world's ground "
                    "truth: occupied precision and recall with a one-cell tolerance, F1, free-cell "
                    "accuracy and coverage (docs/evaluation.md).",
    )
    p.add_argument("log", metavar="LOG", help="a log recorded in the world (.irlog, CARMEN log, "
                                              "ROS 2 bag, MCAP file)")
    add_log_options(p)
    p.add_argument("--world", metavar="NAME|FILE",
                   help="bundled world name or world file (default: the 'world' named in the log's header)")
    p.add_argument("--mapping", default="bayes", metavar="M",
                   help="bayes, direct, inverse, a comma list, or 'all' (default bayes)")
    p.add_argument("--correction", default=None, metavar="C",
                   help="nn, raw, a comma list, or 'all' (default: the sensor profile's, nn for "
                        "the PB9-01 or with --calibration, raw for a laser whose log names it)")
    p.add_argument("--calibration", metavar="FILE",
                   help="a calibration file: its corrector and eq. 1 coefficients replace the paper's")
    add_pose_argument(p)
    p.add_argument("--alpha", type=float, help="eq. 10's alpha (default: the mapper's)")
    p.add_argument("--r-max-cm", "--r-max", type=float, dest="r_max", metavar="CM",
                   help="R_max of eq. 9 in cm (default: the sensor profile's, 300 for the PB9-01)")
    p.add_argument("--cell-cm", "--cell", type=float, dest="cell", metavar="CM", help="cell size in cm (default 5)")
    p.add_argument("--no-return", dest="no_return", choices=("pass", "skip"),
                   help="what a beam without a return does: 'pass' = evidence that it passed every "
                        "cell up to R_max, 'skip' = nothing (default: the mapper's)")
    p.add_argument("--deskew", choices=("on", "off"), default=None,
                   help="map each beam in its direction at its own moment of the sweep (MapperSettings.deskew; "
                        "default: the mapper's, docs/mapping.md)")
    p.add_argument("--tolerance", type=int, default=1, metavar="CELLS",
                   help="occupied-cell tolerance in cells (default 1: the 8-neighbourhood)")
    p.add_argument("--error-png", metavar="FILE",
                   help="write where the map is right and wrong as a PNG (one cell per pixel; with "
                        "several mappings FILE gets -MAPPING-CORRECTION before its suffix); "
                        "colours in docs/evaluation.md")
    add_overwrite_argument(p, "existing --error-png files")
    p.add_argument("--json", action="store_true", help="print the scores as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def _settings(args, mapping: str, correction: str, spec=PB9_01):
    from irmap_gui.core.mapper import MapperSettings

    changes = {"mapping": mapping, "correction": correction, "r_max_cm": spec.r_max_cm}
    if getattr(args, "pose", "auto") != "auto":
        changes["pose"] = args.pose
    if args.alpha is not None:
        changes["alpha"] = args.alpha
    if args.r_max is not None:
        changes["r_max_cm"] = args.r_max
    if args.cell is not None:
        changes["cell_cm"] = args.cell
    if getattr(args, "no_return", None) is not None:
        changes["no_return"] = args.no_return
    if getattr(args, "deskew", None) is not None:
        changes["deskew"] = args.deskew == "on"
    try:
        return MapperSettings(**changes).validate()
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _load_scans(path, spec, quiet: bool, pose: str = "odometry", options=None):
    from irmap_gui.pipeline.offline import load_scans

    p = Path(path)
    bar = Progress(max(p.stat().st_size, 1) if p.is_file() else 1, f"reading {p.name}",
                   quiet=quiet)
    scans, replay = load_scans(p, spec, progress=lambda done, total: bar.update(done), pose=pose,
                               **(options or {}))
    bar.close()
    return scans, replay


def _world_name(args, replay) -> str:
    if args.world:
        return args.world
    meta = replay.meta if isinstance(replay.meta, dict) else {}
    name = meta.get("world")
    if not name:
        raise UserError(f"{args.log}: the log's header names no world; pass --world NAME|FILE")
    return str(name)


def run(args) -> int:
    from irmap_gui.core.mapper import Mapper
    from irmap_gui.core.sensors import default_correction
    from irmap_gui.device.world import World
    from irmap_gui.core.scan import Pose
    from irmap_gui.pipeline.offline import (has_odometry, map_scans, score_map, trajectory_errors,
                                            true_poses_for, truth_for, truth_path_for)

    mappings = _choices(args.mapping, MAPPINGS, "--mapping")
    corrections = _choices(args.correction or "nn", CORRECTIONS, "--correction")
    if args.tolerance < 0:
        raise UserError(f"--tolerance must be >= 0, got {args.tolerance}")
    spec = sensor_from_args(args)
    corrector = None
    if args.calibration:
        from irmap_gui.core.calibration import Calibration

        cal = Calibration.load(args.calibration)
        corrector = cal.corrector
        spec = cal.apply_to(spec)
    if args.correction is None:
        corrections = [default_correction(spec, corrector is not None)]
    combos = [(m, c) for m in mappings for c in corrections]
    settings = {combo: _settings(args, *combo, spec=spec) for combo in combos}  # fail early on bad options
    if args.error_png:
        for combo in combos:
            check_output_file("--error-png", _error_png_path(args.error_png, combo, len(combos) > 1),
                              args.overwrite)

    scans, replay = _load_scans(args.log, spec, quiet=args.quiet, pose=args.pose,
                                options=source_options(args))
    if replay.spec != spec:  # the scanner the log describes: its R_max and corrector where none was given
        spec = replay.spec
        if args.correction is None:
            combos = [(m, default_correction(spec, corrector is not None)) for m in mappings]
        settings = {combo: _settings(args, *combo, spec=spec) for combo in combos}
    try:
        world = World.load(_world_name(args, replay))
    except FileNotFoundError as exc:
        raise UserError(str(exc).strip("'\"")) from None
    recorded_in = replay.meta.get("world") if isinstance(replay.meta, dict) else None
    if recorded_in and recorded_in != world.name:
        print(f"irmap evaluate: warning: {args.log} was recorded in world {recorded_in!r}, "
              f"scoring it against {world.name!r}", file=sys.stderr)
    true = true_poses_for(args.log, scans)
    odometry = has_odometry(scans)
    # the observable truth is what the robot could see from where it was, not
    # from where its (drifting) odometry says it was
    if true is not None:
        poses = [Pose(*map(float, row)) for row in true]
        start = true[0]
    else:
        poses = [s.pose for s in scans] if all(s.pose is not None for s in scans) else None
        sp = world.start_pose
        start = (sp.x_cm, sp.y_cm, sp.theta_rad)
    bar = Progress(len(scans) * len(combos), "mapping", quiet=args.quiet)
    results = []
    cache: dict = {}
    done = 0
    for combo in combos:
        mapper = Mapper(settings[combo], corrector, spec=spec)
        run = map_scans(mapper, scans, progress=lambda k, done=done: bar.update(done + k),
                        start_pose=start)
        done += len(scans)
        # no odometry and no true poses: the run's own poses are all there is
        run_poses = poses if poses is not None else [s.pose for s in run.mapped]
        run_cache = cache if poses is not None else None
        scores = score_map(mapper.grid, world, run_poses, spec, args.tolerance, run_cache)
        if args.error_png:
            _write_error_png(args.error_png, combo, len(combos) > 1, mapper.grid,
                             truth_for(mapper.grid, world, run_poses, spec, run_cache), args.tolerance)
        mapped_true = None
        if true is not None:
            if len(run.mapped) == len(scans):
                mapped_true = true
            else:
                by_seq = {s.seq: row for s, row in zip(scans, true)}
                mapped_true = np.array([by_seq[s.seq] for s in run.mapped]).reshape(-1, 3)
        results.append({"mapping": combo[0], "correction": combo[1],
                        "settings": settings[combo].to_dict(), **scores,
                        "pose": run.stage.resolved_pose,
                        **trajectory_errors(run.poses, mapped_true),
                        "pose_stats": run.stage.stats.as_dict()})
    bar.close()
    g = mapper.grid
    report = {
        "log": str(args.log),
        "world": world.name,
        "scans": len(scans),
        **_format_keys(replay, spec),
        "bad_frames": int(replay.bad_frames),
        "log_problems": len(replay.problems),
        "calibration": str(args.calibration) if args.calibration else None,
        "odometry": odometry,
        "true_poses": str(truth_path_for(args.log)) if true is not None else None,
        "grid": {"rows": int(g.log_odds.shape[0]), "cols": int(g.log_odds.shape[1]),
                 "cell_cm": g.cell_cm, "x0_cm": g.x0_cm, "y0_cm": g.y0_cm},
        "results": results,
    }
    if args.json:
        print(dumps(report, indent=1))
    else:
        _print_table(report)
    return EXIT_OK


def _format_keys(replay, spec) -> dict:
    """``format`` and ``sensor`` for a log that is not an ``.irlog`` (an ``.irlog``'s report is unchanged)."""
    fmt = getattr(replay, "format", "irlog")
    if fmt == "irlog" and spec.n_beams == PB9_01.n_beams and spec.model == PB9_01.model:
        return {}
    from irmap_gui.store.readers import sensor_summary

    return {"format": fmt, "sensor": sensor_summary(spec)}


def _write_error_png(path, combo, several: bool, grid, truth, tolerance: int) -> None:
    from irmap_gui.core.render import save_png
    from irmap_gui.pipeline.offline import error_map

    p = _error_png_path(path, combo, several)
    rgb = error_map(grid, truth, tolerance)
    try:
        save_png(p, rgb)
    except OSError as exc:
        raise UserError(f"cannot write {p}: {exc.strerror or exc}") from None


def _error_png_path(path, combo, several: bool) -> Path:
    p = Path(path)
    if several:
        p = p.with_name(f"{p.stem}-{combo[0]}-{combo[1]}{p.suffix or '.png'}")
    return p


def _print_table(report: dict) -> None:
    g = report["grid"]
    print(f"{report['log']}: {report['scans']} scans in world {report['world']}, "
          f"grid {g['rows']}x{g['cols']} of {g['cell_cm']:g} cm")
    widths = [max(len(k), 6) for k in _SCORES]
    head = f"{'mapping':<8} {'corr':<4} " + " ".join(f"{k:>{w}}" for k, w in zip(_SCORES, widths))
    print(head)
    for r in report["results"]:
        print(f"{r['mapping']:<8} {r['correction']:<4} "
              + " ".join(f"{r[k]:>{w}.3f}" for k, w in zip(_SCORES, widths)))
    if report["true_poses"] or any(r["pose"] != "odometry" for r in report["results"]):
        print(f"poses ({report['true_poses'] or 'no true poses'}): APE RMSE / RPE per metre")
        for r in report["results"]:
            ape = "n/a" if r["ape_rmse_cm"] is None else f"{r['ape_rmse_cm']:.1f} cm"
            rpe = "n/a" if r["rpe_percent"] is None else f"{r['rpe_percent']:.2f} %"
            print(f"{r['mapping']:<8} {r['correction']:<4} {r['pose']}: {ape} / {rpe}")
    names = sorted({n for r in report["results"] for n in r["regions"]})
    if names:
        print("by region, F1 / free accuracy: " + ", ".join(names))
        for r in report["results"]:
            cells = ", ".join(f"{n} {r['regions'][n]['f1']:.3f} / {r['regions'][n]['free_accuracy']:.3f}"
                              for n in names if n in r["regions"])
            print(f"{r['mapping']:<8} {r['correction']:<4} {cells}")
    sys.stdout.flush()

