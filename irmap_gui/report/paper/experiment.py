"""The paper's experiment run through the project's pipeline: the numbers behind the verdicts.

:func:`load_inputs` reads the three logs once; :func:`reproduce` trains the
corrector, maps the paper run with every corrector and mapping (and the
α × R_max sweep), scores each map and hands the numbers to
:func:`.verdicts.judge`. No drawing here: a test gets the verdicts without
matplotlib.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from irmap_gui.core.spec import PB9_01, SIGMA_PAPER
from irmap_gui.errors import UserError
from irmap_gui.report.paper.plan import (CORRECTORS, DEFAULT_NO_RETURN, DEFAULT_RESTARTS,
                                         DEFAULT_SEED, MAPPINGS, NO_RETURN_RULES, SWEEP_ALPHAS,
                                         PAPER_DESKEW, SWEEP_R_MAX_CM)
from irmap_gui.report.paper.verdicts import Claim, cabinet_masks, cabinet_scores, judge


def bundled_logs() -> dict:
    """Paths of the bundled logs, found through the package's resources.

    Returns
    -------
    dict
        ``run``, ``calibration``, ``holdout``: paths in
        :func:`irmap_gui.resources.sample_logs_dir` (the top-level
        ``sample_logs/`` of a checkout, the package data of a wheel); they
        may not exist, and :func:`load_inputs` then says so.
    """
    from irmap_gui.resources import sample_log_path

    return {"run": sample_log_path("lecture_room.irlog"),
            "calibration": sample_log_path("calibration.irlog"),
            "holdout": sample_log_path("calibration_holdout.irlog")}


@dataclass
class MapRun:
    """One map of the paper run and its scores.

    Attributes
    ----------
    corrector, mapping, no_return : str
    scores : dict
        :func:`~irmap_gui.pipeline.offline.score_map` at the one-cell tolerance
        (with ``regions``).
    f1_exact : float
        F1 at zero tolerance.
    cabinet : dict
        :func:`cabinet_scores`.
    prob, counts : (H, W) ndarray or None
        Kept for the figures (only for the maps drawn).
    """

    corrector: str
    mapping: str
    no_return: str
    scores: dict
    f1_exact: float
    cabinet: dict
    prob: np.ndarray | None = None
    counts: np.ndarray | None = None


@dataclass
class PaperResult:
    """Everything :func:`write_report` needs.

    Attributes
    ----------
    calibration : Calibration
        Trained from the calibration run (its ``meta["check"]`` holds the
        held-out run).
    holdout_table : CalibrationTable
    errors : dict of str -> dict
        ``error_stats`` on the held-out run for ``trained``, ``published``.
    errors_training : dict
        ``error_stats`` of the trained corrector on its own stations.
    training : dict
        The training summary.
    sigma_coeffs : (a, b, c)
        Eq. 1 fitted to the calibration run.
    maps : list of MapRun
    sweep : list of dict
        ``alpha``, ``r_max_cm``, ``f1``, ``f1_exact``, ``free_accuracy``,
        ``coverage``, ``surface_free_rate``, ``b_wrongly_free``, ``b_face_recall``
        (bayes, trained corrector, the default no-return rule), and the same
        with the suffix ``_pass`` for the alternative rule.
    claims : list of Claim
    poses : (N, 3) ndarray
        The run's poses (x_cm, y_cm, theta_rad), for Fig. 11.
    truth : GroundTruth
    cabinet_mask, behind_mask : (H, W) ndarray of bool
    grid_frame : dict
        ``cell_cm``, ``x0_cm``, ``y0_cm``, ``rows``, ``cols``.
    settings : dict
        The mapper's settings of the main maps (``MapperSettings.to_dict``).
    inputs : dict
        Log paths, scans, seed, restarts.
    seconds : float
    worlds : WorldsResult or None
        The worlds and drift sections (:func:`~irmap_gui.report.paper.worlds.reproduce_worlds`).
    """

    calibration: object
    holdout_table: object
    errors: dict
    errors_training: dict
    training: dict
    sigma_coeffs: tuple
    maps: list
    sweep: list
    claims: list
    poses: np.ndarray
    truth: object
    cabinet_mask: np.ndarray
    behind_mask: np.ndarray
    grid_frame: dict
    settings: dict
    inputs: dict
    seconds: float = 0.0
    world: object = field(default=None, repr=False)
    worlds: object = None

    def all_claims(self) -> list:
        """The lecture room's claims, then those of the worlds and drift sections (if run)."""
        return list(self.claims) + (self.worlds.claims() if self.worlds is not None else [])

    def map(self, corrector: str, mapping: str, no_return: str = DEFAULT_NO_RETURN) -> MapRun:
        """The :class:`MapRun` of one combination."""
        for m in self.maps:
            if (m.corrector, m.mapping, m.no_return) == (corrector, mapping, no_return):
                return m
        raise KeyError((corrector, mapping, no_return))

    def claim(self, number: int) -> Claim:
        return next(c for c in self.claims if c.number == number)

    def summary(self) -> dict:
        """JSON-able numbers and verdicts (no arrays)."""
        return {
            "inputs": {k: str(v) if isinstance(v, Path) else v for k, v in self.inputs.items()},
            "sigma_coeffs": list(self.sigma_coeffs),
            "sigma_paper": list(SIGMA_PAPER),
            "errors_holdout": self.errors,
            "errors_training": self.errors_training,
            "maps": [{"corrector": m.corrector, "mapping": m.mapping, "no_return": m.no_return,
                      **{k: m.scores[k] for k in _SCORE_KEYS}, "f1_exact": m.f1_exact,
                      "cabinet": m.cabinet} for m in self.maps],
            "sweep": self.sweep,
            "claims": [dataclasses.asdict(c) for c in self.all_claims()],
            **(self.worlds.summary() if self.worlds is not None else {}),
            "seconds": self.seconds,
        }


_SCORE_KEYS = ("precision", "recall", "f1", "free_accuracy", "coverage", "surface_free_rate")


def _load_run(path):
    from irmap_gui.pipeline.offline import load_scans

    scans, replay = load_scans(path, PB9_01)
    poses = np.array([[s.pose.x_cm, s.pose.y_cm, s.pose.theta_rad] for s in scans], dtype=float)
    ranges = np.array([s.ranges_cm for s in scans], dtype=float)
    name = replay.meta.get("world") if isinstance(replay.meta, dict) else None
    if not name:
        raise UserError(f"{path}: the log's header names no world; the paper run must come "
                        "from a known world to be scored")
    return poses, ranges, str(name), [s.pose for s in scans]


def _resolve_pose(pose: str) -> str:
    from irmap_gui.pipeline.pose_stage import resolve_pose

    try:
        return resolve_pose(pose, True)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _tracked_poses(settings, corrector, spec, poses, ranges) -> np.ndarray:
    """The run's poses through the pose stage (match, or slam with its re-map poses)."""
    from irmap_gui.core.mapper import Mapper
    from irmap_gui.core.scan import Pose, Scan
    from irmap_gui.pipeline.offline import map_scans

    scans = [Scan(k, k * spec.scan_period_s, r, Pose(*map(float, p))) for k, (p, r) in enumerate(zip(poses, ranges))]
    run = map_scans(Mapper(settings, corrector, spec=spec), scans)
    return run.poses


def _check_file(path, what):
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such {what} log (irmap paper needs the bundled sample_logs/ "
                        "or --run/--calibration-run/--holdout-run)")
    return p


@dataclass(frozen=True, eq=False)
class PaperInputs:
    """The three logs, read once (:func:`load_inputs`), for several :func:`reproduce` calls.

    Attributes
    ----------
    run_log, calibration_log, holdout_log : Path
    train_run, check_run : LoggedRun
        The calibration run's and the held-out run's stations.
    poses : (N, 3) ndarray
        x_cm, y_cm, theta_rad of each scan of the paper run.
    ranges : (N, n_beams) ndarray
        Its raw readings (cm, NaN = no return).
    pose_objs : list of Pose
    world : World
    """

    run_log: Path
    calibration_log: Path
    holdout_log: Path
    train_run: object
    check_run: object
    poses: np.ndarray
    ranges: np.ndarray
    pose_objs: list
    world: object


def load_inputs(run_log=None, calibration_log=None, holdout_log=None, progress=None) -> PaperInputs:
    """Read the paper run and the two calibration runs (default: :func:`bundled_logs`).

    Raises
    ------
    UserError
        A log is missing, holds no stations or scans, or names no known world.
    """
    from irmap_gui.store.calibration_log import read_calibration_run
    from irmap_gui.device.world import World

    say = progress or (lambda text: None)
    logs = bundled_logs()
    run_log = _check_file(run_log or logs["run"], "paper-run")
    calibration_log = _check_file(calibration_log or logs["calibration"], "calibration")
    holdout_log = _check_file(holdout_log or logs["holdout"], "held-out calibration")
    say(f"reading the paper run {run_log.name}")
    poses, ranges, world_name, pose_objs = _load_run(run_log)
    try:
        world = World.load(world_name)
    except FileNotFoundError as exc:
        raise UserError(f"{run_log}: {str(exc).strip(chr(39) + chr(34))}") from None
    if "B" not in world.regions:
        raise UserError(f"{run_log}: recorded in world {world.name!r}, which names no region B "
                        "(the glossy cabinet); claim 3 needs it")
    say(f"reading the calibration runs {calibration_log.name}, {holdout_log.name}")
    train_run = read_calibration_run(calibration_log)
    check_run = read_calibration_run(holdout_log, beams=train_run.plan.beams)
    return PaperInputs(run_log, calibration_log, holdout_log, train_run, check_run, poses, ranges,
                       pose_objs, world)


def reproduce(inputs: PaperInputs | None = None, *, seed: int = DEFAULT_SEED,
              restarts: int = DEFAULT_RESTARTS, trained_corrector=None, model_changes=None,
              sweep: bool = True, sweep_alphas=SWEEP_ALPHAS, sweep_r_max_cm=SWEEP_R_MAX_CM,
              keep_maps: bool = True, progress=None, on_map=None, pose: str = "auto",
              deskew: bool = PAPER_DESKEW) -> PaperResult:
    """Run the paper's experiment through the pipeline and judge its three claims.

    Parameters
    ----------
    inputs : PaperInputs, optional
        The logs, read (default: :func:`load_inputs` of the bundled logs).
    seed, restarts : int
        Of the corrector's training (Levenberg–Marquardt).
    trained_corrector : Corrector or object with ``correct_cm``, optional
        Use this instead of the corrector trained from the calibration run
        (eq. 1 is still fitted from it). For checking that the verdicts can
        fail: e.g. :class:`~irmap_gui.core.corrector.IdentityCorrector`.
    model_changes : dict, optional
        :class:`~irmap_gui.core.mapper.MapperSettings` fields changed in every
        ``bayes`` map (the paper's model), e.g. ``{"alpha": 0.95}``.
    sweep : bool
        Also map the run over ``sweep_alphas`` × ``sweep_r_max_cm`` (bayes,
        trained corrector, both no-return rules).

    Raises
    ------
    UserError
        ``restarts`` < 1, or a log cannot be read (:func:`load_inputs`).
    keep_maps : bool
        Keep the probability grids of the trained corrector's maps (for the figures).
    progress : callable(str), optional
        Told what is being done, step by step.
    on_map : callable(done, total), optional
        Called after each map is made and scored (for a progress bar).
    pose : {"auto", "odometry", "match", "slam"}
        Where the maps' poses come from (``MapperSettings.pose``; ``auto`` is
        ``odometry`` here, the run having odometry). Otherwise the run is
        tracked once (bayes, trained corrector) through the pose stage and
        every map is made at those poses; the truth stays the logged poses'.
    deskew : bool
        Map each beam from its own moment of the sweep (``MapperSettings.deskew``).
        Off by default: the paper maps every scan from one pose, and this is
        its experiment; the app's default is on (docs/mapping.md, *Deskew*).

    Returns
    -------
    PaperResult
    """
    from irmap_gui.pipeline.offline import score_map
    from irmap_gui.core.calibration import error_stats, fit_calibration
    from irmap_gui.core.corrector import PAPER_CORRECTOR
    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.device.world import ground_truth

    t0 = time.monotonic()
    say = progress or (lambda text: None)
    if restarts < 1:
        raise UserError(f"restarts must be at least 1, got {restarts}")
    if inputs is None:
        inputs = load_inputs(progress=progress)
    model_changes = dict(model_changes or {})
    train_run, check_run = inputs.train_run, inputs.check_run
    run_log, calibration_log, holdout_log = inputs.run_log, inputs.calibration_log, inputs.holdout_log
    poses, ranges, pose_objs, world = inputs.poses, inputs.ranges, inputs.pose_objs, inputs.world
    say("fitting eq. 1 and training the corrector")
    cal, result = fit_calibration(train_run.table, train_run.readings_cm, seed=seed,
                                  restarts=restarts, meta={"source_log": str(calibration_log)})
    if not result.converged:
        say(f"warning: {result.message}")
    corrector = cal.corrector if trained_corrector is None else trained_corrector
    errors = {"trained": error_stats(corrector, check_run.table),
              "published": error_stats(PAPER_CORRECTOR, check_run.table)}
    errors_training = error_stats(corrector, train_run.table)
    cal.meta["check"] = {"log": str(holdout_log), **errors["trained"],
                         "table": check_run.table.to_dict()}
    spec = cal.apply_to(PB9_01)
    correctors = {"trained": corrector, "published": PAPER_CORRECTOR, "raw": None}
    base = dataclasses.replace(MapperSettings(), deskew=bool(deskew)).validate()
    truth_cache: dict = {}
    truth = None
    cabinet = behind = None

    n_main = len(CORRECTORS) * len(MAPPINGS) + 2  # + inverse and bayes with the alternative rule
    n_total = n_main + (2 * len(sweep_alphas) * len(sweep_r_max_cm) if sweep else 0)
    made = 0

    def map_and_score(name, mapping, no_return, changes=None, keep=False):
        nonlocal truth, cabinet, behind, made
        s = dict(mapping=mapping, no_return=no_return,
                 correction="raw" if name == "raw" else "nn")
        if mapping == "bayes":
            s.update(model_changes)
        s.update(changes or {})
        settings = dataclasses.replace(base, **s).validate()
        mapper = Mapper(settings, correctors[name], spec=spec)
        mapper.run(map_poses, ranges)
        grid = mapper.grid
        scores = score_map(grid, world, pose_objs, spec, 1, truth_cache)
        if truth is None or truth.shape != grid.log_odds.shape:
            H, W = grid.log_odds.shape
            truth = ground_truth(world, pose_objs, H, W, grid.cell_cm, grid.x0_cm, grid.y0_cm, spec)
            cabinet, behind = cabinet_masks(world, truth, poses)
        prob = grid.probability()
        exact = score_map(grid, world, pose_objs, spec, 0, truth_cache)["f1"]
        cab = cabinet_scores(prob, truth, cabinet, behind)
        run = MapRun(name, mapping, no_return, scores, exact, cab)
        made += 1
        if on_map is not None:
            on_map(made, n_total)
        if keep and keep_maps:
            run.prob = prob
            run.counts = grid.counts.copy()
        return run, grid

    map_poses = poses
    resolved = _resolve_pose(pose)
    if resolved != "odometry":
        say(f"tracking the run's poses ({resolved})")
        map_poses = _tracked_poses(dataclasses.replace(base, pose=resolved).validate(), corrector, spec,
                                   poses, ranges)
    maps = []
    say("mapping the paper run: {trained, published, raw} x {direct, inverse, bayes}")
    for name in CORRECTORS:
        for mapping in MAPPINGS:
            for rule in NO_RETURN_RULES:
                if mapping == "direct" and rule != DEFAULT_NO_RETURN:
                    continue  # direct mapping ignores beams without a return either way
                if name != "trained" and rule != DEFAULT_NO_RETURN:
                    continue
                run, grid = map_and_score(name, mapping, rule,
                                          keep=(name == "trained"))
                maps.append(run)
    frame = {"cell_cm": grid.cell_cm, "x0_cm": grid.x0_cm, "y0_cm": grid.y0_cm,
             "rows": int(grid.log_odds.shape[0]), "cols": int(grid.log_odds.shape[1])}

    sweep_rows = []
    if sweep:
        say(f"sweeping alpha x R_max ({len(sweep_alphas)} x {len(sweep_r_max_cm)} maps)")
        for r_max in sweep_r_max_cm:
            for alpha in sweep_alphas:
                row = {"alpha": float(alpha), "r_max_cm": float(r_max)}
                for rule in NO_RETURN_RULES:
                    run, _ = map_and_score("trained", "bayes", rule,
                                           {"alpha": float(alpha), "r_max_cm": float(r_max)})
                    sc = run.scores
                    key = "" if rule == DEFAULT_NO_RETURN else f"_{rule}"
                    row.update({f"f1{key}": sc["f1"], f"f1_exact{key}": run.f1_exact,
                                f"free_accuracy{key}": sc["free_accuracy"],
                                f"coverage{key}": sc["coverage"],
                                f"surface_free_rate{key}": sc["surface_free_rate"],
                                f"b_wrongly_free{key}": run.cabinet["wrongly_free"],
                                f"b_face_recall{key}": run.cabinet["face_recall"]})
                sweep_rows.append(row)

    res = PaperResult(
        calibration=cal, holdout_table=check_run.table, errors=errors,
        errors_training=errors_training, training=result.summary(),
        sigma_coeffs=tuple(cal.sigma_coeffs), maps=maps, sweep=sweep_rows, claims=[],
        poses=poses, truth=truth, cabinet_mask=cabinet, behind_mask=behind, grid_frame=frame,
        settings=dataclasses.replace(base, **model_changes).validate().to_dict()
        if model_changes else base.to_dict(),
        inputs={"run_log": str(run_log), "calibration_log": str(calibration_log),
                "holdout_log": str(holdout_log), "scans": int(len(poses)), "world": world.name,
                "seed": int(seed), "restarts": int(restarts),
                "trained_corrector": "trained" if trained_corrector is None else "substituted",
                "model_changes": model_changes, "deskew": bool(deskew),
                **({"pose": resolved} if pose != "auto" else {})},
        world=world,
    )
    res.training.pop("history_mse_m2", None)
    res.claims = [dataclasses.replace(c, world=world.name, pose=resolved) for c in judge(res)]
    res.seconds = time.monotonic() - t0
    return res
