"""``irmap calibrate``: fit a calibration from a recorded calibration run.

The log is decoded through the live path (:class:`~irmap_gui.store.replay.Replay`),
its stations rebuilt from the ``calibration_begin`` / ``station_begin`` /
``station_end`` events, eq. 1 fitted and the corrector trained
(:func:`~irmap_gui.core.calibration.fit_calibration`). ``--check`` scores the
result on another run that training never saw, ``--report`` writes the
paper's figures. See ``docs/calibration.md``.

This module parses arguments and prints; the rules are in
:mod:`irmap_gui.core.calibration_run` (hold-out, check record, eq. 1
agreement) and reading a run in :mod:`irmap_gui.store.calibration_log`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from irmap_gui.commands.outputs import (add_overwrite_argument, check_output_file,
                                       check_output_folder)
from irmap_gui.commands.progress import Progress
from irmap_gui.commands.sensor_option import add_sensor_argument, sensor_from_args
from irmap_gui.core.calibration import (MIN_VALID_READINGS, Calibration, LoggedRun, error_stats,
                                        fit_calibration, plan_for_sensor)
from irmap_gui.core.calibration_run import check_record, held_out_errors, sigma_agreement
from irmap_gui.core.corrector import PAPER_CORRECTOR
from irmap_gui.core.spec import SIGMA_PAPER
from irmap_gui.core.training import GOAL_MSE_M2
from irmap_gui.errors import EXIT_OK, UserError
from irmap_gui.store.calibration_log import read_calibration_run as _read_run

#: ``--beams central``: the centre beam and its two neighbours (±1.78°), averaged per scan.
CENTRAL_BEAMS = (44, 45, 46)


#: the files --report DIR may get (report/calibration_figures.py)
REPORT_FIGURES = ("fig3a_distance.png", "fig3b_distribution.png", "fig3c_sigma.png",
                  "fig6_correction.png", "corrector_curves.png", "training_loss.png")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="fit eq. 1 and train the range corrector from a recorded calibration run",
        description="Rebuild the stations of a recorded calibration run (LOG), fit the random-"
                    "error polynomial (eq. 1) and train the 1-6-2-1 corrector (eq. 2) with "
                    "Levenberg-Marquardt, and write a calibration file. See docs/calibration.md.",
    )
    p.add_argument("log", metavar="LOG", nargs="?",
                   help="an .irlog holding a calibration run (or a calibration file, with "
                        "--report and no -o: draw its figures again); not with --plan")
    add_sensor_argument(p, "the scanner calibrated: a bundled profile name (pb9-01, urg-04lx, "
                           "lms200, generic) or a profile file (default: the one the log's header "
                           "names, else pb9-01); its beams for --beams and for reading the log, "
                           "its range and centre beam for --plan")
    p.add_argument("--plan", action="store_true",
                   help="print the default calibration plan of --sensor (the stations over its "
                        "range, the readings per station, the centre beam) and stop")
    p.add_argument("-o", "--output", metavar="FILE",
                   help="the calibration file to write (JSON); required with a log")
    p.add_argument("--check", metavar="HELD_OUT_LOG",
                   help="another calibration run to score the result on (never trained on)")
    p.add_argument("--report", metavar="DIR",
                   help="write the figures (Fig. 3(a), 3(b), 3(c), Fig. 6, training loss) as PNGs")
    p.add_argument("--station", type=float, default=200.0, metavar="CM",
                   help="with --report: the station shown in Fig. 3(b) (the nearest one; default 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of the training restarts (default 0)")
    p.add_argument("--restarts", type=int, default=8, help="training restarts (default 8)")
    p.add_argument("--max-iter", type=int, default=2000, dest="max_iter", metavar="N",
                   help="iteration cap per restart (default 2000)")
    p.add_argument("--goal", type=float, default=GOAL_MSE_M2, metavar="M2",
                   help="training goal, mean squared error in m^2 (default 2.5e-5, the paper's)")
    p.add_argument("--beams", default=None, metavar="centre|central|I,J,...",
                   help="beams read per scan: the centre beam, the three central beams averaged, "
                        "or a list of beam indices (default: those of the run's plan)")
    p.add_argument("--solver", choices=("lm", "scipy"), default="lm",
                   help="lm (default, repeatable) or scipy (MINPACK's lm via least_squares)")
    p.add_argument("--force", action="store_true",
                   help="write the file even if training did not reach its goal")
    add_overwrite_argument(p, "an existing -o file and the figures in --report DIR")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def parse_beams(text: str | None, n_beams: int = 91, centre_beam: int | None = None):
    """``--beams`` as a plan's beams: None, ``"centre"`` or a tuple of indices.

    ``centre_beam``: the scanner's straight-ahead beam, for ``central``
    (None: the PB9-01's, :data:`CENTRAL_BEAMS`).
    """
    if text is None:
        return None
    t = text.strip().lower()
    if t in ("centre", "center"):
        return "centre"
    if t == "central":
        return CENTRAL_BEAMS if centre_beam is None else (centre_beam - 1, centre_beam, centre_beam + 1)
    try:
        beams = tuple(int(v) for v in t.split(",") if v.strip())
    except ValueError:
        beams = ()
    if not beams or any(not 0 <= b < n_beams for b in beams):
        raise UserError(f"--beams {text!r}: expected centre, central or beam indices "
                        f"0..{n_beams - 1} separated by commas")
    return beams


def read_calibration_run(path, *, beams=None, quiet: bool = True,
                         min_valid: int = MIN_VALID_READINGS, spec=None) -> LoggedRun:
    """:func:`irmap_gui.store.calibration_log.read_calibration_run`, with progress bars on stderr."""
    bars = {}

    def progress(stage, done, total):
        bar = bars.get(stage)
        if bar is None:
            for old in bars.values():
                old.close()
            label = (f"indexing {Path(path).name}" if stage == "indexing"
                     else f"collecting stations of {Path(path).name}")
            bar = bars[stage] = Progress(max(int(total or 0), 1), label, quiet=quiet)
        bar.update(done)

    try:
        return _read_run(path, beams=beams, min_valid=min_valid, progress=progress, spec=spec)
    finally:
        for bar in bars.values():
            bar.close()


def _log_sensor(path):
    from irmap_gui.core.spec import PB9_01
    from irmap_gui.store.readers import irlog_spec

    if not Path(path).is_file():
        raise UserError(f"{path}: no such log file")
    return irlog_spec(path, PB9_01)


def _summary(run_: LoggedRun) -> dict:
    t = run_.table
    return {
        "stations": len(t),
        "from_cm": float(t.distances_cm[0]),
        "to_cm": float(t.distances_cm[-1]),
        "readings_median": int(np.median(t.counts)),
        "problems": list(run_.problems),
    }


def _is_calibration_file(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(64).lstrip()
    except OSError:
        return False
    return head.startswith(b"{")


def redraw(args) -> int:
    """``irmap calibrate CAL.json --report DIR``: the figures of a saved calibration."""
    if args.output or args.check:
        raise UserError(f"{args.log} is a calibration file: it can only be drawn again "
                        "(--report DIR); -o and --check need a recorded log")
    if not args.report:
        raise UserError(f"{args.log} is a calibration file: pass --report DIR to draw its figures")
    from irmap_gui.report.calibration_figures import write_calibration_figures

    check_output_folder("--report", args.report, REPORT_FIGURES, args.overwrite)
    cal = Calibration.load(args.log)
    figures = [str(p) for p in write_calibration_figures(args.report, cal,
                                                         station_cm=args.station)]
    if args.json:
        print(json.dumps({"calibration": str(args.log), "figures": figures}))
    else:
        print(f"figures: {', '.join(Path(f).name for f in figures)} in {Path(figures[0]).parent}")
    return EXIT_OK


def print_plan(args) -> int:
    """``--plan``: the default plan of ``--sensor`` (:func:`plan_for_sensor`)."""
    spec = sensor_from_args(args)
    plan = plan_for_sensor(spec)
    st = plan.stations_cm
    out = {"sensor": spec.name, "model": spec.model, **plan.to_dict(),
           "centre_beam": int(spec.centre_beam), "n_stations": len(st),
           "step_cm": float(st[1] - st[0]) if len(st) > 1 else 0.0,
           "scanning_s": float(len(st) * plan.scans_per_station * spec.scan_period_s)}
    if args.json:
        print(json.dumps(out, indent=None, allow_nan=False))
        return EXIT_OK
    print(f"{spec.model} ({spec.name}): {len(st)} stations, {st[0]:g}-{st[-1]:g} cm every "
          f"{out['step_cm']:g} cm, {plan.scans_per_station} readings each, centre beam "
          f"{spec.centre_beam} of {spec.n_beams}; about {out['scanning_s'] / 60.0:.0f} min of scanning")
    print("stations (cm): " + ", ".join(f"{d:g}" for d in st))
    return EXIT_OK


def run(args) -> int:
    if args.plan:
        if args.log is not None:
            raise UserError("--plan prints the plan of --sensor and takes no LOG")
        return print_plan(args)
    if args.log is None:
        raise UserError("LOG is required: the .irlog of a calibration run (or --plan)")
    if _is_calibration_file(Path(args.log)):
        return redraw(args)
    if not args.output:
        raise UserError("-o/--output FILE is required: where to write the calibration")
    out = check_output_file("-o", args.output, args.overwrite)
    check_output_folder("--report", args.report, REPORT_FIGURES, args.overwrite)
    if args.restarts < 1:
        raise UserError(f"--restarts must be at least 1, got {args.restarts}")
    if args.max_iter < 1:
        raise UserError(f"--max-iter must be at least 1, got {args.max_iter}")
    if not (args.goal >= 0 and np.isfinite(args.goal)):
        raise UserError(f"--goal must be a mean squared error >= 0 in m^2, got {args.goal}")
    # --sensor, else the scanner the log's header names (none: a PB9-01)
    given = sensor_from_args(args) if args.sensor else None
    spec = given if given is not None else _log_sensor(args.log)
    beams = parse_beams(args.beams, spec.n_beams,
                        None if spec.centre_beam == spec.n_beams // 2 else spec.centre_beam)
    quiet = args.quiet or args.json

    train_run = read_calibration_run(args.log, beams=beams, quiet=quiet, spec=spec)
    check_run = None
    if args.check:
        check_run = read_calibration_run(args.check, beams=beams if beams is not None
                                         else train_run.plan.beams, quiet=quiet, spec=given)
    used_beams = train_run.plan.beams
    meta = {
        "source_log": str(args.log),
        "beams": used_beams if isinstance(used_beams, str) else list(used_beams),
        "solver": args.solver,
    }
    if not quiet:
        print("training the corrector ...", file=sys.stderr, flush=True)
    cal, result = fit_calibration(
        train_run.table, train_run.readings_cm, seed=args.seed, restarts=args.restarts,
        max_iter=args.max_iter, meta=meta, solver=args.solver, goal_mse=args.goal,
    )
    report = {
        "log": str(args.log),
        "output": str(out),
        "training_stations": _summary(train_run),
        "beams": meta["beams"],
        "sigma_coeffs": list(cal.sigma_coeffs),
        "sigma_paper": list(SIGMA_PAPER),
        "sigma_max_diff_cm": sigma_agreement(cal.sigma_coeffs),
        "training": result.summary(),
        "errors_training": error_stats(cal.corrector, train_run.table),
        "sensor": spec.name,
    }
    paper = spec.name == "pb9-01"
    if not paper:
        # eq. 1 of the paper is the PB9-01's: another scanner's fit is set against its profile's
        t = train_run.table
        report["sigma_profile"] = [float(c) for c in spec.sigma_coeffs]
        report["sigma_profile_range_cm"] = [float(t.distances_cm[0]), float(t.distances_cm[-1])]
        report["sigma_profile_max_diff_cm"] = sigma_agreement(
            cal.sigma_coeffs, spec.sigma_coeffs, float(t.distances_cm[0]), float(t.distances_cm[-1]))
    if paper:  # the factory default, for comparison: is this calibration better than eq. 2?
        report["paper_corrector_training"] = error_stats(PAPER_CORRECTOR, train_run.table)
    report["training"].pop("history_mse_m2", None)
    if check_run is not None:
        held = held_out_errors(cal, check_run.table)
        report["check"] = {"log": str(args.check), "stations": _summary(check_run), **held}
        if paper:
            report["paper_corrector_check"] = error_stats(PAPER_CORRECTOR, check_run.table)
        cal.meta["check"] = check_record(args.check, held, check_run.table)

    if not result.converged and not args.force:
        raise UserError(
            f"{args.log}: {result.message}; nothing written (pass --force to write it anyway)"
        )
    cal.save(out)
    figures = []
    if args.report:
        from irmap_gui.report.calibration_figures import write_calibration_figures

        figures = [str(p) for p in write_calibration_figures(
            args.report, cal, holdout=None if check_run is None else check_run.table,
            station_cm=args.station)]
    report["figures"] = figures

    if args.json:
        print(json.dumps(report, indent=None, allow_nan=False))
    else:
        _print_text(report, train_run, check_run)
    return EXIT_OK


def _print_text(r: dict, train_run: LoggedRun, check_run) -> None:
    s = r["training_stations"]
    print(f"{r['log']}: {s['stations']} stations, {s['from_cm']:g}-{s['to_cm']:g} cm, "
          f"{s['readings_median']} readings each (median); beams: "
          f"{r['beams'] if isinstance(r['beams'], str) else ','.join(map(str, r['beams']))}")
    for p in train_run.problems:
        print(f"  warning: {p}")
    a, b, c = r["sigma_coeffs"]
    pa, pb, pc = r["sigma_paper"]
    print("eq. 1, sigma(d) = a d^2 + b d + c (cm):")
    print(f"  {'':8}{'a':>11}{'b':>11}{'c':>9}")
    print(f"  {'fitted':8}{a:>11.6f}{b:>11.5f}{c:>9.4f}")
    if "sigma_profile" in r:
        qa, qb, qc = r["sigma_profile"]
        lo, hi = r["sigma_profile_range_cm"]
        print(f"  {'profile':8}{qa:>11.6f}{qb:>11.5f}{qc:>9.4f}")
        print(f"  largest difference of the two curves over {lo:g}-{hi:g} cm: "
              f"{r['sigma_profile_max_diff_cm']:.3f} cm")
    else:
        print(f"  {'paper':8}{pa:>11.6f}{pb:>11.5f}{pc:>9.4f}")
        print(f"  largest difference of the two curves over 10-300 cm: {r['sigma_max_diff_cm']:.3f} cm")
    if not isinstance(r["beams"], str) and len(r["beams"]) > 1:
        print(f"  note: {len(r['beams'])} beams averaged per scan: this sigma is that of their "
              "average (about 1/sqrt(n) of one beam's); the mapper applies eq. 1 to single beams")
    t = r["training"]
    print(f"corrector: {t['message']} ({t['seconds']:.2f} s)")

    def row(label, e):
        return (f"  {label:<36}{e['raw_rms_cm']:>9.2f}{e['raw_max_cm']:>7.2f}"
                f"{e['corrected_rms_cm']:>9.2f}{e['corrected_max_cm']:>7.2f}")

    print(f"{'error against the true distance, cm':<38}{'raw RMS':>9}{'max':>7}{'NN RMS':>9}{'max':>7}")
    e = r["errors_training"]
    print(row(f"training stations ({e['n_stations']})", e))
    if "check" in r:
        h = r["check"]
        print(row(f"held-out run ({h['n_stations']})", h))
        print(f"  held-out stds against the fitted eq. 1: RMS {h['sigma_rms_cm']:.3f} cm")
    pt = r.get("paper_corrector_training")  # the PB9-01's network: only for a PB9-01
    if pt is not None:
        line = f"  the published network (eq. 2) instead: NN RMS {pt['corrected_rms_cm']:.2f} cm"
        if "paper_corrector_check" in r:
            line += f" on the training stations, {r['paper_corrector_check']['corrected_rms_cm']:.2f} held-out"
        print(line)
    if "check" in r:
        for p in check_run.problems:
            print(f"  warning: {p}")
    print(f"wrote {r['output']}")
    if r["figures"]:
        print(f"figures: {', '.join(Path(f).name for f in r['figures'])} in "
              f"{Path(r['figures'][0]).parent}")
