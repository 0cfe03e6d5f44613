"""``irmap paper``: reproduce the paper's experiment and write the report.

Runs the bundled calibration runs and the paper-experiment run through the
pipeline (:func:`irmap_gui.report.paper.reproduce`), judges the paper's three
claims with stated margins and writes a Markdown report with its figures
(:func:`irmap_gui.report.paper.write_report`). Beyond the lecture room it
simulates a run of every bundled world and the drift runs (``irmap
simulate``'s recorder, into a temporary folder) and judges the claims on
each (:func:`irmap_gui.report.paper.reproduce_worlds`). See
``docs/paper-reproduction.md``, which is this command's output.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from irmap_gui.commands.evaluate import add_pose_argument
from irmap_gui.commands.outputs import add_overwrite_argument, check_output_folder
from irmap_gui.commands.progress import Progress
from irmap_gui.errors import EXIT_CHECK_FAILED, EXIT_OK, UserError
from irmap_gui.jsonable import dumps


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "paper",
        help="reproduce the paper's experiment: figures, map scores and the three claims' verdicts",
        description="Train the corrector from the bundled calibration run, check it on the held-"
                    "out run, map the paper run with {trained, published, no} correction x "
                    "{direct, inverse, bayes}, score the maps against the ground truth, sweep "
                    "alpha and R_max; then simulate a run of every bundled world and of the "
                    "lecture room and the loop world with drifting odometry, judge the claims on "
                    "each, and write OUT/paper-reproduction.md with its figures in "
                    "OUT/paper-reproduction/. Exit status 1 when a judged claim does not hold "
                    "on any world.",
    )
    p.add_argument("--out", metavar="DIR", default=".",
                   help="folder for paper-reproduction.md and paper-reproduction/ (default: the "
                        "current folder; 'docs' regenerates the committed report)")
    p.add_argument("--run", metavar="LOG", help="the paper-experiment run (default: the bundled "
                                                 "sample_logs/lecture_room.irlog)")
    p.add_argument("--calibration-run", metavar="LOG", dest="calibration_run",
                   help="the calibration run to train on (default: sample_logs/calibration.irlog)")
    p.add_argument("--holdout-run", metavar="LOG", dest="holdout_run",
                   help="the held-out calibration run (default: sample_logs/calibration_holdout.irlog)")
    p.add_argument("--seed", type=int, default=0, help="seed of the training restarts (default 0)")
    p.add_argument("--restarts", type=int, default=8, help="training restarts (default 8)")
    p.add_argument("--no-sweep", action="store_true", dest="no_sweep",
                   help="skip the alpha x R_max sweep")
    # the default is the report's plan, read when the command runs: building the parser
    # must not import the report (matplotlib, scipy)
    p.add_argument("--worlds", metavar="NAMES",
                   help="comma-separated worlds simulated and judged beside the lecture room "
                        "(default: office_thin, corridor_doors, cluttered_lab, loop_ring, the "
                        "bundled worlds of docs/worlds.md; 'none' for none)")
    p.add_argument("--scans", type=int, metavar="N",
                   help="at most N scans per simulated run (default: each world's standard run)")
    p.add_argument("--no-drift", action="store_true", dest="no_drift",
                   help="skip the drift section (lecture room and loop world with drifting odometry)")
    p.add_argument("--deskew", choices=("on", "off"), default=None,
                   help="map each beam from its own moment of the sweep (MapperSettings.deskew). "
                        "Default off: the paper maps every scan from one pose, and the report is its "
                        "experiment; 'on' judges the claims as the app maps by default "
                        "(docs/mapping.md, Deskew)")
    add_pose_argument(p)
    add_overwrite_argument(p, "the report already in OUT")
    p.add_argument("--json", action="store_true",
                   help="print the numbers and verdicts as one JSON object and write no files")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def _worlds_plan(args):
    from irmap_gui.device.world import World
    from irmap_gui.report.paper.plan import WorldsPlan

    from irmap_gui.report.paper.plan import PAPER_DESKEW, WORLDS

    if args.worlds is None:
        names = WORLDS
    elif args.worlds.strip() == "none":
        names = ()
    else:
        names = tuple(w.strip() for w in args.worlds.split(",") if w.strip())
    for name in names:
        try:
            world = World.load(name)
        except FileNotFoundError as exc:
            raise UserError(f"--worlds: {str(exc).strip(chr(39) + chr(34))}") from None
        if not world.path:
            raise UserError(f"--worlds: world {name!r} has no path for the robot to drive")
    if args.scans is not None and args.scans < 10:
        raise UserError(f"--scans must be at least 10, got {args.scans}")
    return WorldsPlan(worlds=names, scans=args.scans, drift=not args.no_drift,
                      deskew=PAPER_DESKEW if args.deskew is None else args.deskew == "on")


def _simulator(folder: Path):
    """``simulate(world, seed, scans, odom_scale, odom_drift)``: a run recorded as ``irmap
    simulate --log`` does, with its true poses beside it."""
    from irmap_gui.commands.simulate import record_path_run
    from irmap_gui.device.world import World

    def simulate(name, seed, scans, odom_scale, odom_drift):
        world = World.load(name)
        robot = dict(world.robot, odometry_scale=float(odom_scale),
                     odometry_drift_deg_per_m=float(odom_drift))
        world = World(**{**world.__dict__, "robot": robot})
        n = world.scans or 635
        n = min(n, scans) if scans else n
        path = folder / f"{name}-s{seed}-{odom_scale:g}-{odom_drift:g}.irlog"
        record_path_run(path, world, n, seed=seed, truth_for=path)
        return path

    return simulate


def run(args) -> int:
    import time

    from irmap_gui.report.paper import load_inputs, reproduce, reproduce_worlds, write_report

    if args.restarts < 1:
        raise UserError(f"--restarts must be at least 1, got {args.restarts}")
    plan = _worlds_plan(args)
    out = Path(args.out)
    if not args.json:
        check_output_folder("--out", out, ["paper-reproduction.md"], args.overwrite)
    quiet = args.quiet or args.json

    def say(text):
        if not quiet:
            print(f"irmap paper: {text}", file=sys.stderr, flush=True)

    t0 = time.monotonic()
    inputs = load_inputs(args.run, args.calibration_run, args.holdout_run, progress=say)
    bar = None

    def on_map(done, total):
        nonlocal bar
        if bar is None:
            bar = Progress(total, "mapping and scoring", quiet=quiet)
        bar.update(done)
        if done == total:
            bar.close()

    res = reproduce(inputs, seed=args.seed, restarts=args.restarts, sweep=not args.no_sweep,
                    keep_maps=not args.json, progress=say, on_map=on_map, pose=args.pose,
                    deskew=plan.deskew)
    # always: the lecture room's own bayes >= inverse line is judged here too
    with tempfile.TemporaryDirectory(prefix="irmap-paper-") as tmp:
        res.worlds = reproduce_worlds(res, _simulator(Path(tmp)), plan, keep_maps=not args.json,
                                      progress=say)
    res.seconds = time.monotonic() - t0
    claims = res.all_claims()
    held = all(c.holds for c in claims if c.judged)
    if args.json:
        print(dumps(res.summary()))
        return EXIT_OK if held else EXIT_CHECK_FAILED
    say("drawing the figures and writing the report")
    command = "irmap paper --out " + (str(args.out) if args.out != "." else ".") \
        + (" --deskew on" if plan.deskew else "") + (" -f" if args.overwrite else "")
    md = write_report(out, res, command=command)
    for c in res.claims:
        print(f"claim {c.number}: {c.line}")
    failing = [c for c in claims if c.judged and not c.holds]
    judged = sum(1 for c in claims if c.judged)
    print(f"{judged - len(failing)} of {judged} judged claims hold"
          + ("" if not failing else ": fails " + ", ".join(
              f"claim {c.number} in {c.world} ({c.pose}"
              + (f", odometry {c.odom_scale:.1%} / {c.odom_drift_deg_per_m:g} °/m" if c.odom_scale
                 or c.odom_drift_deg_per_m else "") + ")" for c in failing)))
    print(f"wrote {md} and its figures in {md.with_suffix('')}")
    return EXIT_OK if held else EXIT_CHECK_FAILED
