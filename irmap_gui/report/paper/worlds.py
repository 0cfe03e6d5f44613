"""The paper's claims beyond the lecture room's bundled run: every bundled world, and drift.

:func:`reproduce_worlds` simulates a run of each world of the plan
(:class:`~irmap_gui.report.paper.plan.WorldsPlan`) with a fixed seed, maps it
with the corrector trained for the lecture room (the same scanner), scores
the maps against the world's ground truth seen from the run's *true* poses,
and judges the claims on each run (:mod:`.verdicts`): claim 1 on the run's
own readings against the true ranges, claim 2 and bayes ≥ inverse on its
maps, claim 3 where the world has glossy surfaces (else not judged). The
drift section maps the lecture room with drifting odometry through the pose
stage (``odometry``, ``match``, ``slam``), judges the claims again at
:data:`~irmap_gui.report.paper.plan.JUDGED_DRIFT` with ``match``, and maps
the loop world before and after its loop is closed.

The simulation itself is the caller's (``simulate``: the ``irmap simulate``
of the commands layer): the report only reads the logs it is handed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from irmap_gui.report.paper.plan import (BEHIND_CM, DRIFT_SEED, JUDGED_DRIFT, JUDGED_DRIFT_POSE,
                                         LOOP_DRIFT, LOOP_WORLD, RANGE_BIN_CM, RANGE_BIN_MIN,
                                         PAPER_DESKEW, RANGE_OUTLIER_CM, WORLD_SEED, WorldsPlan)
from irmap_gui.report.paper.verdicts import (cabinet_masks, cabinet_scores,
                                             claim_bayes_direct, claim_bayes_inverse,
                                             claim_cabinet, claim_glossy, claim_range_error,
                                             claim_not_judged)

#: Cells within this distance (cm) of a glossy surface are its face (claim 3 off the lecture room).
GLOSSY_FACE_CM = 15.0
#: The maps of a judged run: label -> (mapping, no_return).
JUDGED_MAPS = {"direct": ("direct", "skip"), "inverse": ("inverse", "skip"),
               "bayes": ("bayes", "skip"), "bayes_pass": ("bayes", "pass")}


@dataclass
class WorldMap:
    """One map of a world run: its scores, and the grids when kept for the figures."""

    mapping: str
    no_return: str
    scores: dict
    f1_exact: float
    cabinet: dict = field(default_factory=dict)
    prob: np.ndarray | None = None
    counts: np.ndarray | None = None


@dataclass
class WorldRun:
    """A simulated run of one world, mapped with one pose source, and what it showed.

    Attributes
    ----------
    world, pose : str
    odom_scale, odom_drift_deg_per_m : float
    seed, scans : int
    maps : dict of str -> WorldMap
        ``bayes`` always; ``direct``, ``inverse``, ``bayes_pass`` for a judged run.
    claims : list of Claim
        Empty for a run that is only mapped (the drift table's other cells).
    range_error : dict or None
        Claim 1's measure (:func:`range_errors`).
    trajectory : dict
        ``ape_rmse_cm``, ``rpe_percent`` of the map poses against the true ones.
    poses, true_poses : (N, 3) ndarray
    frame : dict
        The grid's ``cell_cm``, ``x0_cm``, ``y0_cm``, ``rows``, ``cols``.
    world_obj : World
    truth : GroundTruth
    """

    world: str
    pose: str
    odom_scale: float
    odom_drift_deg_per_m: float
    seed: int
    scans: int
    maps: dict
    claims: list
    range_error: dict | None
    trajectory: dict
    poses: np.ndarray
    true_poses: np.ndarray
    frame: dict
    world_obj: object = field(default=None, repr=False)
    truth: object = field(default=None, repr=False)

    def summary(self) -> dict:
        return {"world": self.world, "pose": self.pose, "odom_scale": self.odom_scale,
                "odom_drift_deg_per_m": self.odom_drift_deg_per_m, "seed": self.seed,
                "scans": self.scans,
                "maps": [{"label": k, "mapping": m.mapping, "no_return": m.no_return,
                          **{s: m.scores[s] for s in _SCORE_KEYS}, "f1_exact": m.f1_exact}
                         for k, m in self.maps.items()],
                "range_error": self.range_error, **self.trajectory}


_SCORE_KEYS = ("precision", "recall", "f1", "free_accuracy", "coverage", "surface_free_rate")


@dataclass
class WorldsResult:
    """What the worlds and drift sections show.

    Attributes
    ----------
    lecture_room : list of Claim
        The bundled run's bayes ≥ inverse line (its three claims are the main result's).
    worlds : list of WorldRun
        One judged run per world of the plan (odometry, exact).
    drift : list of WorldRun
        The lecture room at each drift level with each pose source.
    drift_judged : WorldRun or None
        The lecture room at :data:`JUDGED_DRIFT` with ``match``, judged.
    loop : list of WorldRun
        The loop world with drifting odometry: odometry, match, slam.
    plan : WorldsPlan
    """

    lecture_room: list
    worlds: list
    drift: list
    drift_judged: WorldRun | None
    loop: list
    plan: WorldsPlan

    def claims(self) -> list:
        """Every claim judged (or not) here, in report order."""
        out = list(self.lecture_room)
        for run in self.worlds:
            out += run.claims
        if self.drift_judged is not None:
            out += self.drift_judged.claims
        return out

    def summary(self) -> dict:
        return {"worlds": [r.summary() for r in self.worlds],
                "drift": [r.summary() for r in self.drift],
                "drift_judged": self.drift_judged.summary() if self.drift_judged else None,
                "loop": [r.summary() for r in self.loop]}


def range_errors(ranges_cm, true_poses, world, spec, corrector) -> dict:
    """Claim 1 on a run: the systematic range error of its readings, raw and corrected.

    Each reading is compared with the true distance along its beam, cast in
    the world from the robot's true pose at the beam's own time (interpolated
    between the true poses of the scan and the one before over the sweep,
    ``sensor.sweep_s`` ending at the scan's time stamp). Beams whose first
    surface is glossy or glass, beyond the sensor's range, without a return or
    more than :data:`RANGE_OUTLIER_CM` off (mirrored beams, beams grazing an
    edge) are left out. The readings are binned by true distance
    (:data:`RANGE_BIN_CM`); the error of a bin is the median of its readings'
    errors (a station mean, as the calibration's, without the noise); bins
    with fewer than :data:`RANGE_BIN_MIN` readings are dropped.

    Returns
    -------
    dict
        ``raw_rms_cm``, ``raw_max_cm``, ``corrected_rms_cm``, ``corrected_max_cm``
        over the bins, ``n_bins``, ``n_readings``.
    """
    from irmap_gui.device.world import cast_rays

    R = np.asarray(ranges_cm, dtype=float)
    P = np.asarray(true_poses, dtype=float)
    n = spec.n_beams
    period = float(spec.scan_period_s)
    ratio = min(float(world.sensor.get("sweep_s", period)) / period, 1.0) if period > 0 else 0.0
    frac = 1.0 - ratio * (1.0 - np.arange(n) / max(n - 1, 1))
    m = spec.mount
    excluded = world.glossy.copy()
    if world.glass is not None:
        excluded |= world.glass
    truths, raws = [], []
    for lo in range(1, len(P), 64):
        k = np.arange(lo, min(lo + 64, len(P)))
        prev, cur = P[k - 1], P[k]
        d = cur - prev
        d[:, 2] = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi
        bp = prev[:, None, :] + frac[None, :, None] * d[:, None, :]  # (K, n, 3)
        c, s = np.cos(bp[..., 2]), np.sin(bp[..., 2])
        ox = bp[..., 0] + c * m.x_cm - s * m.y_cm
        oy = bp[..., 1] + s * m.x_cm + c * m.y_cm
        ang = bp[..., 2] + m.theta_rad + np.asarray(spec.beam_angles_rad)[None, :]
        hits = cast_rays(np.stack([ox.ravel(), oy.ravel()], axis=1),
                         np.stack([np.cos(ang).ravel(), np.sin(ang).ravel()], axis=1),
                         world.segments)
        true = hits.distance_cm
        bad = (hits.segment < 0) | excluded[np.maximum(hits.segment, 0)]
        true = np.where(bad, np.nan, true)
        truths.append(true)
        raws.append(R[k].ravel())
    if not truths:
        return {"raw_rms_cm": math.nan, "raw_max_cm": math.nan, "corrected_rms_cm": math.nan,
                "corrected_max_cm": math.nan, "n_bins": 0, "n_readings": 0}
    true = np.concatenate(truths)
    raw = np.concatenate(raws)
    ok = (np.isfinite(true) & np.isfinite(raw) & (raw > 0) & (true >= spec.min_range_cm)
          & (true <= spec.max_range_cm) & (np.abs(raw - true) <= RANGE_OUTLIER_CM))
    true, raw = true[ok], raw[ok]
    cor = np.asarray(corrector.correct_cm(raw), dtype=float)
    bins = np.floor(true / RANGE_BIN_CM).astype(int)
    raw_e, cor_e = [], []
    for b in np.unique(bins):
        sel = bins == b
        if sel.sum() < RANGE_BIN_MIN:
            continue
        raw_e.append(float(np.median(raw[sel] - true[sel])))
        cor_e.append(float(np.median(cor[sel] - true[sel])))
    raw_e, cor_e = np.array(raw_e), np.array(cor_e)
    if not len(raw_e):
        return {"raw_rms_cm": math.nan, "raw_max_cm": math.nan, "corrected_rms_cm": math.nan,
                "corrected_max_cm": math.nan, "n_bins": 0, "n_readings": int(ok.sum())}
    return {"raw_rms_cm": float(np.sqrt(np.mean(raw_e ** 2))),
            "raw_max_cm": float(np.max(np.abs(raw_e))),
            "corrected_rms_cm": float(np.sqrt(np.mean(cor_e ** 2))),
            "corrected_max_cm": float(np.max(np.abs(cor_e))),
            "n_bins": int(len(raw_e)), "n_readings": int(ok.sum())}


def glossy_masks(world, truth) -> tuple[np.ndarray, np.ndarray] | None:
    """Claim 3's cells off the lecture room: a glossy surface's face and what lies round it.

    ``face``: cells whose centre lies within :data:`GLOSSY_FACE_CM` of a glossy
    segment; ``near``: the other cells within :data:`BEHIND_CM` of one (in
    front of, beside and behind the surface: only those not truly free count
    as wrongly freed). None when the world has no glossy surface.
    """
    seg = world.segments[world.glossy]
    if not len(seg):
        return None
    H, W = truth.shape
    xs = truth.x0_cm + np.arange(W) * truth.cell_cm
    ys = truth.y0_cm - np.arange(H) * truth.cell_cm
    X, Y = np.meshgrid(xs, ys)
    dist = np.full((H, W), np.inf)
    for x1, y1, x2, y2 in seg:
        ex, ey = x2 - x1, y2 - y1
        ll = ex * ex + ey * ey
        t = np.clip(((X - x1) * ex + (Y - y1) * ey) / ll, 0.0, 1.0) if ll > 0 else 0.0
        dist = np.minimum(dist, np.hypot(X - (x1 + t * ex), Y - (y1 + t * ey)))
    face = dist <= GLOSSY_FACE_CM
    return face, (dist <= BEHIND_CM) & ~face


def _region_scores(prob, truth, mask, tolerance_cells=1) -> dict:
    from irmap_gui.core.evaluate import evaluate_map

    p_in = np.array(prob, dtype=float)
    p_in[~mask] = math.nan
    return evaluate_map(p_in, truth.occupied, truth.observable & mask, free_truth=truth.free,
                        known=truth.visible & mask, tolerance_cells=tolerance_cells)


def load_run(path, pose: str, spec):
    """The scans of a simulated log, its world and the scans' true poses (``RUN.truth.npz``)."""
    from irmap_gui.device.world import World
    from irmap_gui.errors import UserError
    from irmap_gui.pipeline.offline import load_scans, true_poses_for

    scans, replay = load_scans(path, spec, pose=pose)
    world = World.load(replay.meta["world"])
    true = true_poses_for(path, scans)
    if true is None:
        raise UserError(f"{path}: no true scan poses beside the log ({path}.truth.npz)")
    return scans, world, true


def map_run(path, *, spec, corrector, pose: str, judged: bool, keep: bool, odom_scale=0.0,
            odom_drift=0.0, seed=0, deskew: bool = PAPER_DESKEW) -> WorldRun:
    """Map one simulated log with ``pose`` and score it; judge the claims when ``judged``.

    The pose stage tracks the run once (the paper's model, the trained
    corrector); every map is then made at those poses, as
    :func:`~irmap_gui.report.paper.reproduce` does for the lecture room.
    """
    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.core.scan import Pose
    from irmap_gui.pipeline.offline import map_scans, score_map, trajectory_errors

    scans, world, true = load_run(path, pose, spec)
    base = dataclasses.replace(MapperSettings(), deskew=bool(deskew)).validate()
    ranges = np.array([s.ranges_cm for s in scans], dtype=float)
    stamps = np.array([s.t_s for s in scans], dtype=float)
    if pose == "odometry":
        map_poses = np.array([[s.pose.x_cm, s.pose.y_cm, s.pose.theta_rad] for s in scans])
        mapped_true, mapped_ranges, mapped_t = true, ranges, stamps
    else:
        tracker = Mapper(dataclasses.replace(base, pose=pose).validate(), corrector, spec=spec)
        run = map_scans(tracker, scans, start_pose=true[0])
        by_seq = {s.seq: k for k, s in enumerate(scans)}
        idx = np.array([by_seq[s.seq] for s in run.mapped], dtype=int)
        map_poses, mapped_true, mapped_ranges, mapped_t = run.poses, true[idx], ranges[idx], stamps[idx]
    true_objs = [Pose(*map(float, p)) for p in true]
    cache: dict = {}
    wanted = JUDGED_MAPS if judged else {"bayes": JUDGED_MAPS["bayes"]}
    maps, truth, grid = {}, None, None
    for label, (mapping, rule) in wanted.items():
        settings = dataclasses.replace(base, mapping=mapping, no_return=rule).validate()
        mapper = Mapper(settings, corrector, spec=spec)
        mapper.run(map_poses, mapped_ranges, mapped_t)
        grid = mapper.grid
        scores = score_map(grid, world, true_objs, spec, 1, cache)
        exact = score_map(grid, world, true_objs, spec, 0, cache)["f1"]
        truth = next(iter(cache.values()))
        m = WorldMap(mapping, rule, scores, exact)
        if keep or judged:  # claim 3's measures need the grids
            m.prob, m.counts = grid.probability(), grid.counts.copy()
        maps[label] = m
    frame = {"cell_cm": grid.cell_cm, "x0_cm": grid.x0_cm, "y0_cm": grid.y0_cm,
             "rows": int(grid.log_odds.shape[0]), "cols": int(grid.log_odds.shape[1])}
    res = WorldRun(world.name, pose, float(odom_scale), float(odom_drift), int(seed), len(scans),
                   maps, [], None, trajectory_errors(map_poses, mapped_true), map_poses, true,
                   frame, world, truth)
    if judged:
        res.range_error = range_errors(ranges, true, world, spec, corrector)
        res.claims = _judge_run(res, true)
        if not keep:
            for m in maps.values():
                m.prob = m.counts = None
    return res


def _judge_run(run: WorldRun, true) -> list:
    world, truth, maps = run.world_obj, run.truth, run.maps
    c1 = claim_range_error(run.range_error)
    c2 = claim_bayes_direct(maps["bayes"], maps["direct"])
    glossy = glossy_masks(world, truth) if world.name != "lecture_room" else None
    if world.name == "lecture_room" and "B" in world.regions:
        cabinet, behind = cabinet_masks(world, truth, true)
        for m in maps.values():
            if m.prob is None:
                raise ValueError("judging claim 3 needs the maps' grids (keep=True)")
            m.cabinet = cabinet_scores(m.prob, truth, cabinet, behind)
        c3 = claim_cabinet(maps["direct"], {"skip": maps["bayes"], "pass": maps["bayes_pass"]})
        if not maps["direct"].cabinet["face_cells"]:
            c3 = claim_not_judged(3, c3.title, "the run does not see cabinet B")
    elif glossy is not None:
        face, near = glossy
        measures = {}
        for label, m in maps.items():
            if m.prob is None:
                raise ValueError("judging claim 3 needs the maps' grids (keep=True)")
            cab = cabinet_scores(m.prob, truth, face, near)
            cab["region_f1"] = _region_scores(m.prob, truth, face)["f1"]
            m.cabinet = cab
            measures[label] = cab
        c3 = claim_glossy(measures["direct"], {"skip": measures["bayes"],
                                               "pass": measures["bayes_pass"]},
                          int(world.glossy.sum()))
        if not measures["direct"]["face_cells"]:
            c3 = claim_not_judged(3, c3.title, "the run does not see the glossy surfaces")
    else:
        c3 = claim_not_judged(3, "The method is robust to the faults of specular reflection.",
                              "the world has no glossy surface")
    c4 = claim_bayes_inverse(maps["bayes"], maps["inverse"])
    tag = dict(world=run.world, pose=run.pose, odom_scale=run.odom_scale,
               odom_drift_deg_per_m=run.odom_drift_deg_per_m)
    return [dataclasses.replace(c, **tag) for c in (c1, c2, c3, c4)]


def reproduce_worlds(res, simulate, plan: WorldsPlan | None = None, *, spec=None, keep_maps=True,
                     progress=None, pose_note=None) -> WorldsResult:
    """The worlds and drift sections for a lecture-room result ``res`` (:func:`reproduce`).

    Parameters
    ----------
    res : PaperResult
        Its trained corrector (``res.calibration``) maps every run; its maps
        give the lecture room's bayes ≥ inverse line.
    simulate : callable(world, seed, scans, odom_scale, odom_drift_deg_per_m) -> Path
        Records a run of the world (``scans`` None: the world's standard run)
        with its true poses beside it (``irmap simulate --log``).
    plan : WorldsPlan
    progress : callable(str), optional
    """
    from irmap_gui.core.spec import PB9_01

    plan = plan or WorldsPlan()
    say = progress or (lambda text: None)
    corrector = res.calibration.corrector if res.inputs.get("trained_corrector") == "trained" \
        else None
    if corrector is None:
        raise ValueError("reproduce_worlds needs the trained corrector of the lecture room")
    spec = spec or res.calibration.apply_to(PB9_01)
    tag = dict(world=res.inputs.get("world", "lecture_room"), pose=res.inputs.get("pose", "odometry"))
    b, inv = res.map("trained", "bayes"), res.map("trained", "inverse")
    lecture = [dataclasses.replace(claim_bayes_inverse(b, inv), **tag)]
    logs: dict = {}

    def log(world, seed, scale, drift):
        key = (world, seed, scale, drift)
        if key not in logs:
            say(f"simulating {world} (seed {seed}, " + ("exact odometry)" if not scale and not drift
                else f"odometry {scale:.1%} long, {drift:g} °/m)"))
            logs[key] = simulate(world, seed, plan.scans, scale, drift)
        return logs[key]

    worlds = []
    for name in plan.worlds:
        path = log(name, WORLD_SEED, 0.0, 0.0)
        say(f"mapping and judging {name}")
        worlds.append(map_run(path, spec=spec, corrector=corrector, pose="odometry", judged=True,
                              keep=keep_maps, seed=WORLD_SEED, deskew=plan.deskew))
    drift, judged, loop = [], None, []
    if plan.drift:
        for label, scale, deg in plan.drift_levels:
            path = log("lecture_room", DRIFT_SEED, scale, deg)
            for pose in plan.drift_poses:
                say(f"mapping the lecture room, odometry {label}, pose {pose}")
                is_judged = (scale, deg) == JUDGED_DRIFT and pose == JUDGED_DRIFT_POSE
                run = map_run(path, spec=spec, corrector=corrector, pose=pose, judged=is_judged,
                              keep=keep_maps, odom_scale=scale, odom_drift=deg, seed=DRIFT_SEED,
                              deskew=plan.deskew)
                drift.append(run)
                if is_judged:
                    judged = run
        if judged is None and JUDGED_DRIFT_POSE in plan.drift_poses:
            scale, deg = JUDGED_DRIFT
            path = log("lecture_room", DRIFT_SEED, scale, deg)
            say(f"lecture room, odometry {scale:.1%} / {deg:g} °/m, pose {JUDGED_DRIFT_POSE}, judged")
            judged = map_run(path, spec=spec, corrector=corrector, pose=JUDGED_DRIFT_POSE,
                             judged=True, keep=keep_maps, odom_scale=scale, odom_drift=deg,
                             seed=DRIFT_SEED, deskew=plan.deskew)
        scale, deg = LOOP_DRIFT
        path = log(LOOP_WORLD, DRIFT_SEED, scale, deg)
        for pose in plan.drift_poses:
            say(f"mapping {LOOP_WORLD}, odometry {scale:.1%} / {deg:g} °/m, pose {pose}")
            loop.append(map_run(path, spec=spec, corrector=corrector, pose=pose, judged=False,
                                keep=keep_maps, odom_scale=scale, odom_drift=deg,
                                seed=DRIFT_SEED, deskew=plan.deskew))
    return WorldsResult(lecture, worlds, drift, judged, loop, plan)


def exit_claims_hold(claims) -> bool:
    """Whether every judged claim holds (the claims not judged do not count)."""
    return all(c.holds for c in claims if c.judged)
