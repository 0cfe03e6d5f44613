"""The paper's three claims judged on the experiment's numbers, and claim 3's measures.

:func:`judge` applies the margins of :mod:`.plan` to a :class:`PaperResult`;
:func:`cabinet_masks` and :func:`cabinet_scores` are claim 3's measures in
and behind the glossy cabinet B, which :func:`.experiment.reproduce` takes
for every map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from irmap_gui.core.evaluate import P_FREE, P_OCCUPIED, dilate
from irmap_gui.errors import UserError
from irmap_gui.report.paper.plan import (ALTERNATIVE_NO_RETURN, BEHIND_CM, CLAIM1_MAX_FRACTION,
                                         CLAIM1_RMS_FRACTION, CLAIM2_F1_GAIN,
                                         CLAIM2_PRECISION_GAIN, DEFAULT_NO_RETURN,
                                         NO_RETURN_RULES)

if TYPE_CHECKING:
    from irmap_gui.report.paper.experiment import PaperResult


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims and its verdict on our numbers.

    Attributes
    ----------
    number : int
        1, 2 or 3 (``../shared`` design notes §1 order); 4 is the project's own
        line, the paper's model against the fixed inverse model (:func:`claim_bayes_inverse`).
    title : str
        The claim in the paper's words.
    holds : bool or None
        None when the claim is not judged (``judged`` False).
    margin : str
        The rule that decides ``holds``.
    line : str
        One sentence: holds or does not, and by how much.
    measured : dict
        The numbers the rule was applied to.
    world, pose : str
        The world of the run and where its map poses came from (``MapperSettings.pose``).
    odom_scale, odom_drift_deg_per_m : float
        The run's odometry error (``irmap simulate --odom-scale/--odom-drift``).
    judged : bool
        False when the world has nothing to judge the claim on (claim 3 without
        a glossy surface); such a claim never makes ``irmap paper`` fail.
    """

    number: int
    title: str
    holds: bool | None
    margin: str
    line: str
    measured: dict
    world: str = "lecture_room"
    pose: str = "odometry"
    odom_scale: float = 0.0
    odom_drift_deg_per_m: float = 0.0
    judged: bool = True


def cabinet_masks(world, truth, poses) -> tuple[np.ndarray, np.ndarray]:
    """Cells of region B and of the band behind it, on the truth's grid.

    The band is the strip of :data:`BEHIND_CM` beyond region B's bounding box
    on the side facing away from the run (the side of B's centre farther from
    the mean robot position, along the axis where they differ most), over
    the same extent across.

    Returns
    -------
    cabinet : (H, W) ndarray of bool
        Cells whose centre lies in region ``B``.
    behind : (H, W) ndarray of bool
        Cells of the band behind it (not in ``cabinet``).
    """
    from irmap_gui.device.world import points_in_polygon

    if "B" not in world.regions:
        raise UserError(f"world {world.name!r} names no region B (the glossy cabinet); "
                        "claim 3 needs it")
    cabinet = truth.regions["B"]
    poly = np.asarray(world.regions["B"], dtype=float)
    xmin, ymin = poly.min(axis=0)
    xmax, ymax = poly.max(axis=0)
    cx, cy = (xmin + xmax) / 2.0, (ymin + ymax) / 2.0
    P = np.asarray(poses, dtype=float)
    dx, dy = cx - float(np.mean(P[:, 0])), cy - float(np.mean(P[:, 1]))
    if abs(dx) >= abs(dy):
        x0, x1 = (xmax, xmax + BEHIND_CM) if dx > 0 else (xmin - BEHIND_CM, xmin)
        band = [[x0, ymin], [x1, ymin], [x1, ymax], [x0, ymax]]
    else:
        y0, y1 = (ymax, ymax + BEHIND_CM) if dy > 0 else (ymin - BEHIND_CM, ymin)
        band = [[xmin, y0], [xmax, y0], [xmax, y1], [xmin, y1]]
    H, W = truth.shape
    xs = truth.x0_cm + np.arange(W) * truth.cell_cm
    ys = truth.y0_cm - np.arange(H) * truth.cell_cm
    X, Y = np.meshgrid(xs, ys)
    behind = points_in_polygon(X, Y, np.asarray(band)) & ~cabinet
    return cabinet, behind


def cabinet_scores(prob, truth, cabinet, behind, tolerance_cells: int = 1) -> dict:
    """Claim 3's measures in and behind cabinet B.

    Parameters
    ----------
    prob : (H, W) ndarray
        p(occupied).
    truth : GroundTruth
    cabinet, behind : (H, W) ndarray of bool
        :func:`cabinet_masks`.

    Returns
    -------
    dict
        ``face_cells`` (observable cells of region B: the cabinet's face and
        what a noise-free scan hits beside it), ``face_recall`` (of those, the
        fraction with a classed-occupied cell within the tolerance),
        ``wrongly_free`` (cells of region B or the band behind it that are
        classed free, p ≤ 0.35, but are not truly free: the cabinet, the wall
        behind it, the outside), ``wrongly_free_in_b``, ``wrongly_free_behind``,
        ``not_free_cells`` (how many such cells there are).
    """
    p = np.asarray(prob, dtype=float)
    finite = np.isfinite(p)
    occ = finite & (p >= P_OCCUPIED)
    free = finite & (p <= P_FREE)
    face = truth.observable & cabinet
    n_face = int(face.sum())
    recalled = int((face & dilate(occ, tolerance_cells)).sum())
    wrong = free & ~truth.free
    zone = cabinet | behind
    return {
        "face_cells": n_face,
        "face_recalled": recalled,
        "face_recall": recalled / n_face if n_face else 0.0,
        "wrongly_free": int((wrong & zone).sum()),
        "wrongly_free_in_b": int((wrong & cabinet).sum()),
        "wrongly_free_behind": int((wrong & behind).sum()),
        "not_free_cells": int((zone & ~truth.free).sum()),
    }


def judge(res: PaperResult) -> list[Claim]:
    """The three claims' verdicts from the numbers of ``res`` (margins: module docstring)."""
    e = res.errors["trained"]
    rms_ratio = e["corrected_rms_cm"] / e["raw_rms_cm"] if e["raw_rms_cm"] else math.inf
    max_ratio = e["corrected_max_cm"] / e["raw_max_cm"] if e["raw_max_cm"] else math.inf
    holds1 = rms_ratio < CLAIM1_RMS_FRACTION and max_ratio < CLAIM1_MAX_FRACTION
    c1 = Claim(
        1, "The NN correction greatly reduces the range error due to nonlinearity.", holds1,
        f"held-out RMS after correction < {CLAIM1_RMS_FRACTION:.2g} × raw RMS and maximum "
        f"< {CLAIM1_MAX_FRACTION:.2g} × raw maximum",
        (f"{'Holds' if holds1 else 'Does not hold'}: on the held-out run the trained corrector "
         f"brings the RMS error from {e['raw_rms_cm']:.2f} to {e['corrected_rms_cm']:.2f} cm "
         f"({rms_ratio:.1%} of raw; the margin is {CLAIM1_RMS_FRACTION:.0%}) and the maximum from "
         f"{e['raw_max_cm']:.2f} to {e['corrected_max_cm']:.2f} cm ({max_ratio:.1%}; margin "
         f"{CLAIM1_MAX_FRACTION:.0%})."),
        {"rms_ratio": rms_ratio, "max_ratio": max_ratio, **e},
    )

    b, d = res.map("trained", "bayes"), res.map("trained", "direct")
    c2 = claim_bayes_direct(b, d)

    c3 = claim_cabinet(d, {rule: res.map("trained", "bayes", rule) for rule in NO_RETURN_RULES})
    return [c1, c2, c3]


def claim_bayes_direct(b, d) -> Claim:
    """Claim 2 from the Bayesian and the direct :class:`MapRun` of one run.

    The margins are those of :mod:`irmap_gui.report.paper`'s docstring.
    """
    gain_f1 = b.scores["f1"] - d.scores["f1"]
    gain_precision = b.scores["precision"] - d.scores["precision"]
    gain_exact = b.f1_exact - d.f1_exact
    holes_b, holes_d = b.scores["surface_free_rate"], d.scores["surface_free_rate"]
    holds2 = gain_f1 >= CLAIM2_F1_GAIN and gain_precision >= CLAIM2_PRECISION_GAIN
    # where direct mapping is already near perfect, no map can lead it by the margin: say so
    headroom = 1.0 - d.scores["f1"]
    beyond = (f" No map can meet the F1 margin here: the direct map's F1 leaves {headroom:.3f} to a "
              "perfect map." if headroom < CLAIM2_F1_GAIN else "")
    return Claim(
        2, "Probabilistic processing gives a far better map than direct mapping (Fig. 10 vs Fig. 12).",
        holds2,
        f"at `irmap evaluate`'s one-cell tolerance, F1(bayes) − F1(direct) ≥ {CLAIM2_F1_GAIN:g} and "
        f"precision(bayes) − precision(direct) ≥ {CLAIM2_PRECISION_GAIN:g} (the speckle of "
        "Fig. 10 is occupied cells where there is nothing); the exact-cell F1 and the holes are "
        "reported, not judged",
        (f"{'Holds' if holds2 else 'Does not hold'}: at the one-cell tolerance F1 "
         f"{b.scores['f1']:.3f} against {d.scores['f1']:.3f} ({gain_f1:+.3f}; margin "
         f"+{CLAIM2_F1_GAIN:g}) and precision {b.scores['precision']:.3f} against "
         f"{d.scores['precision']:.3f} ({gain_precision:+.3f}; margin +{CLAIM2_PRECISION_GAIN:g}); "
         f"exact-cell F1 {b.f1_exact:.3f} against {d.f1_exact:.3f} ({gain_exact:+.3f}); holes in "
         f"the observed surfaces {holes_b:.1%} against {holes_d:.1%} (direct mapping never "
         "erases a hit)." + beyond),
        {"f1_bayes": b.scores["f1"], "f1_direct": d.scores["f1"], "gain_f1": gain_f1,
         "precision_bayes": b.scores["precision"], "precision_direct": d.scores["precision"],
         "gain_precision": gain_precision, "f1_exact_bayes": b.f1_exact,
         "f1_exact_direct": d.f1_exact, "gain_exact": gain_exact,
         "holes_bayes": holes_b, "holes_direct": holes_d, "f1_headroom_direct": headroom},
    )


def claim_cabinet(d, bayes: dict) -> Claim:
    """Claim 3 at cabinet B from the direct :class:`MapRun` and the Bayesian one of each
    no-return rule (``bayes[rule]``), their ``cabinet`` measures taken."""
    dc = d.cabinet
    d_b_f1 = d.scores["regions"]["B"]["f1"]
    per_rule = {}
    for rule in NO_RETURN_RULES:
        m = bayes[rule]
        bc, b_f1 = m.cabinet, m.scores["regions"]["B"]["f1"]
        per_rule[rule] = {
            "holds": bc["wrongly_free"] < dc["wrongly_free"] and b_f1 >= d_b_f1,
            "wrongly_free_bayes": bc["wrongly_free"], "region_b_f1_bayes": b_f1,
            "face_recall_bayes": bc["face_recall"],
        }
    default, alt = per_rule[DEFAULT_NO_RETURN], per_rule[ALTERNATIVE_NO_RETURN]

    def part(rule, r):
        return (f"with no_return = {rule}, {r['wrongly_free_bayes']} cells wrongly freed "
                f"(direct {dc['wrongly_free']}) and region B F1 {r['region_b_f1_bayes']:.3f} "
                f"(direct {d_b_f1:.3f}, face recall {r['face_recall_bayes']:.3f} against "
                f"{dc['face_recall']:.3f}): {'holds' if r['holds'] else 'does not hold'}")

    holds3 = default["holds"]
    return Claim(
        3, "The method is robust to the faults of specular reflection at the glossy cabinet B.", holds3,
        "fewer cells wrongly freed in and behind B than direct mapping, and region B's F1 at the "
        "one-cell tolerance (the face found, without phantom cells) at least as high; judged with "
        f"the mapper's default no_return = {DEFAULT_NO_RETURN}, reported for "
        f"{ALTERNATIVE_NO_RETURN} too",
        (f"{'Holds' if holds3 else 'Does not hold'} with the default no-return rule: "
         f"{part(DEFAULT_NO_RETURN, default)}; {part(ALTERNATIVE_NO_RETURN, alt)}"
         + (" — a beam lost to specular reflection, taken as passing up to R_max, clears the "
            "cabinet and the wall behind it." if not alt["holds"] else ".")),
        {"direct_wrongly_free": dc["wrongly_free"], "direct_face_recall": dc["face_recall"],
         "direct_region_b_f1": d_b_f1, "by_rule": per_rule},
    )


def claim_range_error(e: dict) -> Claim:
    """Claim 1 on a run's own readings (:func:`~irmap_gui.report.paper.worlds.range_errors`),
    by the held-out run's margins."""
    rms_ratio = e["corrected_rms_cm"] / e["raw_rms_cm"] if e["raw_rms_cm"] else math.inf
    max_ratio = e["corrected_max_cm"] / e["raw_max_cm"] if e["raw_max_cm"] else math.inf
    holds = bool(rms_ratio < CLAIM1_RMS_FRACTION and max_ratio < CLAIM1_MAX_FRACTION)
    return Claim(
        1, "The NN correction greatly reduces the range error due to nonlinearity.", holds,
        f"over the run's readings binned by true distance ({e['n_bins']} bins of "
        f"{e['n_readings']} readings, median error per bin), RMS after correction < "
        f"{CLAIM1_RMS_FRACTION:.2g} × raw RMS and maximum < {CLAIM1_MAX_FRACTION:.2g} × raw maximum",
        (f"{'Holds' if holds else 'Does not hold'}: the trained corrector brings the range error "
         f"from {e['raw_rms_cm']:.2f} to {e['corrected_rms_cm']:.2f} cm RMS ({rms_ratio:.1%} of "
         f"raw) and the maximum from {e['raw_max_cm']:.2f} to {e['corrected_max_cm']:.2f} cm "
         f"({max_ratio:.1%})."),
        {"rms_ratio": rms_ratio, "max_ratio": max_ratio, **e},
    )


def claim_bayes_inverse(b, inv) -> Claim:
    """The project's line: the paper's model (bayes) at least as good as the fixed inverse
    model in F1 at the one-cell tolerance (``b``, ``inv``: maps with ``scores``)."""
    fb, fi = b.scores["f1"], inv.scores["f1"]
    holds = bool(fb >= fi)
    reason = "" if holds else (
        f" (precision {b.scores['precision']:.3f} against {inv.scores['precision']:.3f}, recall "
        f"{b.scores['recall']:.3f} against {inv.scores['recall']:.3f}, holes "
        f"{b.scores['surface_free_rate']:.1%} against {inv.scores['surface_free_rate']:.1%})")
    return Claim(
        4, "The paper's model maps at least as well as the fixed inverse model one would use "
           "otherwise.", holds,
        "F1(bayes) ≥ F1(inverse) at `irmap evaluate`'s one-cell tolerance (inverse: OctoMap's "
        "hit 0.7 / miss 0.4)",
        (f"{'Holds' if holds else 'Does not hold'}: F1 {fb:.3f} against {fi:.3f} "
         f"({fb - fi:+.4f}){reason}."),
        {"f1_bayes": fb, "f1_inverse": fi, "gain_f1": fb - fi,
         "precision_bayes": b.scores["precision"], "precision_inverse": inv.scores["precision"],
         "recall_bayes": b.scores["recall"], "recall_inverse": inv.scores["recall"]},
    )


def claim_glossy(direct: dict, bayes: dict, n_surfaces: int) -> Claim:
    """Claim 3 at a world's glossy surfaces (not the lecture room's cabinet B).

    ``direct``, ``bayes[rule]``: :func:`cabinet_scores` over the glossy faces
    (:func:`~irmap_gui.report.paper.worlds.glossy_masks`) with ``region_f1``,
    the F1 over the faces' cells; the rule of claim 3 applied to them.
    """
    per_rule = {}
    for rule in NO_RETURN_RULES:
        m = bayes[rule]
        per_rule[rule] = {"holds": bool(m["wrongly_free"] < direct["wrongly_free"]
                                        and m["region_f1"] >= direct["region_f1"]),
                          "wrongly_free_bayes": m["wrongly_free"],
                          "region_f1_bayes": m["region_f1"], "face_recall_bayes": m["face_recall"]}
    default = per_rule[DEFAULT_NO_RETURN]

    def part(rule, r):
        return (f"with no_return = {rule}, {r['wrongly_free_bayes']} cells wrongly freed "
                f"(direct {direct['wrongly_free']}) and F1 over the faces "
                f"{r['region_f1_bayes']:.3f} (direct {direct['region_f1']:.3f}): "
                f"{'holds' if r['holds'] else 'does not hold'}")

    holds = default["holds"]
    return Claim(
        3, "The method is robust to the faults of specular reflection at the glossy surfaces.",
        holds,
        f"at the world's {n_surfaces} glossy surface segments, fewer cells wrongly freed within "
        f"{BEHIND_CM:g} cm of them than direct mapping, and the F1 over their faces (cells within "
        "15 cm) at least as high; judged with the default no_return = "
        f"{DEFAULT_NO_RETURN}, reported for {ALTERNATIVE_NO_RETURN} too",
        (f"{'Holds' if holds else 'Does not hold'} with the default no-return rule: "
         f"{part(DEFAULT_NO_RETURN, default)}; "
         f"{part(ALTERNATIVE_NO_RETURN, per_rule[ALTERNATIVE_NO_RETURN])}."),
        {"direct_wrongly_free": direct["wrongly_free"], "direct_region_f1": direct["region_f1"],
         "direct_face_recall": direct["face_recall"], "by_rule": per_rule},
    )


def claim_not_judged(number: int, title: str, why: str) -> Claim:
    """A claim the run has nothing to judge it on: shown, never failing the report."""
    return Claim(number, title, None, "—", f"Not judged: {why}.", {}, judged=False)
