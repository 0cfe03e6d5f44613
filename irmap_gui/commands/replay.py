"""``irmap replay LOG``: decode a recorded log as live, map it, print a summary.

The log goes through the same decoder, scan assembler and mapper as live
data (:mod:`irmap_gui.pipeline.offline`). Options choose the mapping (``bayes`` = the paper, ``direct``,
``inverse``), the range correction (``nn`` or ``raw``) and a calibration file;
outputs are a PNG, the log-odds grid as ``.npz`` and a session.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from irmap_gui.commands.log_options import add_log_options, source_options
from irmap_gui.commands.outputs import add_overwrite_argument, check_output_file
from irmap_gui.commands.evaluate import add_pose_argument
from irmap_gui.commands.progress import Progress
from irmap_gui.commands.sensor_option import sensor_from_args
from irmap_gui.core.settings import CORRECTIONS, MAPPINGS
from irmap_gui.core.spec import PB9_01
from irmap_gui.errors import EXIT_OK, UserError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "replay",
        help="map a recorded log (.irlog, CARMEN, ROS 2 bag, MCAP) and print a summary",
        description="Decode a recorded log exactly as live data (same decoder, same bad-frame "
                    "counts), map its scans, and print a summary. A CARMEN log, a ROS 2 bag or an "
                    "MCAP file is read by its own reader. See docs/irlog.md, docs/log-formats.md.",
    )
    p.add_argument("log", metavar="LOG", help="the log: .irlog, CARMEN log (plain or gzipped), "
                                              "ROS 2 bag folder or .db3, MCAP file")
    add_log_options(p)
    p.add_argument("--mapping", choices=MAPPINGS, default="bayes",
                   help="bayes: the paper's sensor model (default); direct: readings written "
                        "straight into the grid; inverse: fixed hit/miss log-odds (OctoMap)")
    p.add_argument("--correction", choices=CORRECTIONS, default=None,
                   help="nn: correct readings with the network; raw: use them as read (default: "
                        "the sensor profile's, nn for the PB9-01 or with --calibration, raw for "
                        "a laser whose log names it)")
    p.add_argument("--calibration", metavar="FILE",
                   help="a calibration file (irmap calibrate): its corrector and sigma coefficients")
    add_pose_argument(p)
    p.add_argument("--alpha", type=float, metavar="A",
                   help="false-detection weight of eq. 10, 0 <= A < 1 (default: the mapper's)")
    p.add_argument("--r-max-cm", type=float, metavar="CM",
                   help="R_max of eq. 9 (default: the sensor profile's, 300 for the PB9-01)")
    p.add_argument("--cell-cm", type=float, metavar="CM", help="cell size (default 5)")
    p.add_argument("--deskew", choices=("on", "off"), default=None,
                   help="map each beam in its direction at its own moment of the sweep (MapperSettings.deskew; "
                        "default: the mapper's, docs/mapping.md)")
    p.add_argument("--scans", type=int, metavar="N", help="map only the first N scans")
    p.add_argument("--png", metavar="FILE", help="write the map as a colour PNG")
    p.add_argument("--png-scale", metavar="K", type=int, default=1,
                   help="with --png: K x K pixels per cell (1 to 16, default 1)")
    p.add_argument("--crop", action="store_true",
                   help="with --png: cut the picture to the observed cells plus a margin "
                        "(without it the whole grid, room it grew into included)")
    p.add_argument("--crop-margin", type=int, default=10, metavar="CELLS",
                   help="with --crop: cells kept around the observed ones (default 10)")
    p.add_argument("--map-out", metavar="FILE.npz",
                   help="write log_odds, counts, cell_cm, x0_cm, y0_cm (numpy .npz, no pickles)")
    p.add_argument("--session", metavar="OUT.irmap", help="save the run as a session")
    add_overwrite_argument(p, "existing --png, --map-out and --session files")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def _settings(args, spec=PB9_01, calibrated: bool = False):
    from irmap_gui.core.mapper import MapperSettings
    from irmap_gui.core.sensors import default_correction

    correction = args.correction or default_correction(spec, calibrated)
    changes = {"mapping": args.mapping, "correction": correction, "r_max_cm": spec.r_max_cm}
    if getattr(args, "pose", "auto") != "auto":
        changes["pose"] = args.pose
    for opt, name in (("alpha", "alpha"), ("r_max_cm", "r_max_cm"), ("cell_cm", "cell_cm")):
        v = getattr(args, opt)
        if v is not None:
            if not math.isfinite(v):
                raise UserError(f"--{opt.replace('_', '-')} must be a finite number, got {v}")
            changes[name] = float(v)
    if getattr(args, "deskew", None) is not None:
        changes["deskew"] = args.deskew == "on"
    try:
        return MapperSettings(**changes).validate()
    except ValueError as exc:
        raise UserError(f"bad mapping settings: {exc}") from None


def _save_npz(path: Path, grid) -> None:
    """``np.savez`` written atomically: never a half-written map."""
    from irmap_gui.atomic import atomic_write

    atomic_write(path, lambda f: np.savez(
        f, log_odds=np.asarray(grid.log_odds, dtype=np.float64),
        counts=np.asarray(grid.counts, dtype=np.uint32),
        cell_cm=np.float64(grid.cell_cm), x0_cm=np.float64(grid.x0_cm),
        y0_cm=np.float64(grid.y0_cm)))


def run(args) -> int:
    from irmap_gui.core.mapper import Mapper
    from irmap_gui.pipeline.offline import map_scans, open_replay

    png = check_output_file("--png", args.png, args.overwrite, ".png")
    if not 1 <= args.png_scale <= 16:
        raise UserError(f"--png-scale must be 1 to 16 pixels per cell, got {args.png_scale}")
    if args.crop_margin < 0:
        raise UserError(f"--crop-margin must be 0 or more cells, got {args.crop_margin}")
    npz = check_output_file("--map-out", args.map_out, args.overwrite, ".npz")
    session_path = check_output_file("--session", args.session, args.overwrite)
    if args.scans is not None and args.scans < 0:
        raise UserError(f"--scans must be >= 0, got {args.scans}")
    spec, corrector, calibration = sensor_from_args(args), None, None
    settings = _settings(args, spec, bool(args.calibration))
    if args.calibration:
        from irmap_gui.core.calibration import Calibration

        calibration = Calibration.load(args.calibration)
        corrector = calibration.corrector
        spec = calibration.apply_to(spec)

    t0 = time.perf_counter()
    size = max(Path(args.log).stat().st_size, 1) if Path(args.log).is_file() else 1
    bar = Progress(size, "reading log", quiet=args.quiet)
    replay = open_replay(args.log, spec, progress=lambda done, total: bar.update(done),
                         **source_options(args))
    if replay.spec != spec:  # the scanner the log describes: its R_max and corrector where none was given
        spec = replay.spec
        settings = _settings(args, spec, calibration is not None)
    bar.close()
    for p in replay.problems:
        print(f"irmap replay: warning: {p}", file=sys.stderr)
    for msg in replay.device_problems:
        print(f"irmap replay: warning: {args.log}: {msg}", file=sys.stderr)

    try:
        mapper = Mapper(settings, corrector, spec=spec)
    except ValueError as exc:
        raise UserError(f"cannot map with these settings: {exc}") from None
    n = replay.n_scans if args.scans is None else min(args.scans, replay.n_scans)
    bar = Progress(n, "mapping", quiet=args.quiet)
    run = map_scans(mapper, replay.iter_scans(0, n), progress=bar.update, keep_scans=False)
    stage = run.stage
    bar.close()
    without_pose = run.without_pose
    mapped = run.mapped
    seconds = time.perf_counter() - t0

    outputs = {}
    grid = mapper.grid
    if png is not None:
        from irmap_gui.core.render import render_map_rgb, save_png

        p_occ, counts = grid.probability(), grid.counts
        if args.crop:  # as export --crop: the observed cells plus a margin
            from irmap_gui.core.region import observed_box

            box = observed_box(counts)
            if box is not None:
                h, w = counts.shape
                m = args.crop_margin
                r0, r1, c0, c1 = max(box[0] - m, 0), min(box[1] + m, h), max(box[2] - m, 0), min(box[3] + m, w)
                p_occ, counts = p_occ[r0:r1, c0:c1], counts[r0:r1, c0:c1]
        rgb = render_map_rgb(p_occ, counts)
        if args.png_scale > 1:  # nearest neighbour: every cell stays one colour
            rgb = rgb.repeat(args.png_scale, axis=0).repeat(args.png_scale, axis=1)
        save_png(png, rgb)
        outputs["png"] = str(png)
    if npz is not None:
        _save_npz(npz, grid)
        outputs["map_out"] = str(npz)
    if session_path is not None:
        from irmap_gui.store.session import save_session, session_from_run

        trajectory, corrected = run.trajectory_array(), None
        if stage.active:
            # the map is made at the corrected poses; the odometry is kept beside them
            corrected = mapped
            trajectory = [[s.t_s, *odo] for s, odo in zip(mapped, stage.odometry_trajectory)
                          if np.all(np.isfinite(odo))]
        as_irlog = getattr(replay, "irlog_bytes", None)  # a session keeps one log format
        session = session_from_run(as_irlog() if as_irlog else replay.path, mapper, trajectory, settings=settings,
                                   corrected_trajectory=corrected,
                                   calibration=calibration, scan_index=len(run.trajectory),
                                   notes=f"irmap replay {Path(args.log).name}", sensor=spec)
        save_session(session_path, session)
        outputs["session"] = str(session_path)

    ms = mapper.stats
    summary = replay.summary()
    from irmap_gui.store.readers import sensor_summary

    summary["format"] = getattr(replay, "format", "irlog")
    summary["sensor"] = sensor_summary(spec)
    summary.update({
        "scans": n,
        "scans_in_log": replay.n_scans,
        "mapped_scans": ms.scans,
        "scans_skipped": ms.scans_skipped + without_pose,
        "scans_without_pose": without_pose,
        "skipped_beams": ms.beams_no_return + ms.beams_invalid,
        "beams_returned": ms.beams_returned,
        "beams_no_return": ms.beams_no_return,
        "beams_invalid": ms.beams_invalid,
        "seconds": seconds,
        "scans_per_s": n / seconds if seconds > 0 else float("inf"),
        "mapping": settings.mapping,
        "correction": settings.correction,
        "r_max_cm": settings.r_max_cm,
        "calibration": str(args.calibration) if args.calibration else None,
        "pose": stage.resolved_pose,
        "pose_stats": stage.stats.as_dict(),
        "grid": {"rows": int(grid.log_odds.shape[0]), "cols": int(grid.log_odds.shape[1]),
                 "cell_cm": float(grid.cell_cm), "x0_cm": float(grid.x0_cm),
                 "y0_cm": float(grid.y0_cm)},
        "outputs": outputs,
    })
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        print(_human(summary))
    return EXIT_OK


def _pose_line(st: dict) -> str:
    if st["mode"] == "odometry":
        return " (as recorded)"
    fb = ", ".join(f"{k} {v}" for k, v in st["fallbacks"].items())
    score = "n/a" if st["mean_score"] is None else f"{st['mean_score']:.2f}"
    text = f" ({st['matched']} of {st['scans']} scans matched, mean score {score}"
    text += f"; fallbacks {fb})" if fb else ")"
    if st["mode"] == "slam":
        text += f", {st['loop_closures']} loop closures"
    return text


def _human(s: dict) -> str:
    reasons = ", ".join(f"{k} {v}" for k, v in s["bad_frames_by_reason"].items())
    beams = s["beams_returned"] + s["skipped_beams"]
    lines = [
        f"log:           {s['path']} ({s['format']}, {s['log_seconds']:.1f} s recorded)",
        f"sensor:        {s['sensor']['model']}, {s['sensor']['n_beams']} beams",
        f"scans:         {s['scans']} of {s['scans_in_log']} in the log; mapped {s['mapped_scans']}, "
        f"skipped {s['scans_skipped']} ({s['scans_without_pose']} without pose); "
        f"dropped {s['dropped_scans']}, out of order {s['out_of_order_scans']}",
        f"bad frames:    {s['bad_frames']}" + (f" ({reasons})" if reasons else ""),
        f"skipped beams: {s['skipped_beams']} of {beams} "
        f"({s['beams_no_return']} no return, {s['beams_invalid']} invalid)",
        f"mapping:       {s['mapping']}, correction {s['correction']}"
        + (f", calibration {s['calibration']}" if s["calibration"] else ""),
        f"pose:          {s['pose']}" + _pose_line(s["pose_stats"]),
        f"time:          {s['seconds']:.2f} s ({s['scans_per_s']:.0f} scans/s)",
    ]
    if s["unusable_frames"]:
        lines.append("unusable:      " + ", ".join(f"{k} {v}" for k, v in s["unusable_frames"].items()))
    for key, label in (("png", "png"), ("map_out", "map"), ("session", "session")):
        if key in s["outputs"]:
            lines.append(f"wrote {label}:{' ' * (8 - len(label))}{s['outputs'][key]}")
    return "\n".join(lines)
