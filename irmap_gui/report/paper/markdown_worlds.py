"""The report's sections beyond the lecture room: every bundled world, and drifting odometry."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from irmap_gui.report.paper.figures import plot_runs
from irmap_gui.report.paper.plan import (CLAIM2_F1_GAIN, CLAIM2_PRECISION_GAIN, DRIFT_SEED,
                                         JUDGED_DRIFT, JUDGED_DRIFT_POSE, LOOP_DRIFT, LOOP_WORLD,
                                         RANGE_BIN_CM, RANGE_BIN_MIN, RANGE_OUTLIER_CM,
                                         WORLD_SEED)

if TYPE_CHECKING:
    from irmap_gui.report.paper.experiment import PaperResult

_CLAIM_NAMES = {1: "1: NN correction", 2: "2: bayes vs direct", 3: "3: glossy surfaces",
                4: "bayes ≥ inverse"}


def _drift_label(scale: float, deg: float) -> str:
    return "exact" if not scale and not deg else f"{scale * 100:g} %, {deg:g} °/m"


def _run_label(c) -> str:
    text = f"`{c.world}`"
    if c.pose != "odometry" or c.odom_scale or c.odom_drift_deg_per_m:
        text += f" ({c.pose}, {_drift_label(c.odom_scale, c.odom_drift_deg_per_m)})"
    return text


def _reason(c) -> str:
    """What a claim's verdict rests on, in a few words (the failing part when it fails)."""
    m = c.measured
    if not c.judged:
        return c.line.removeprefix("Not judged: ").rstrip(".")
    if c.number == 1:
        return f"RMS {m['rms_ratio']:.1%} of raw, max {m['max_ratio']:.1%}"
    if c.number == 2:
        parts = [f"F1 {m['gain_f1']:+.3f}", f"precision {m['gain_precision']:+.3f}"]
        if not c.holds:
            short = []
            if m["gain_f1"] < CLAIM2_F1_GAIN:
                short.append(f"F1 {m['gain_f1']:+.3f} < +{CLAIM2_F1_GAIN:g}")
            if m["gain_precision"] < CLAIM2_PRECISION_GAIN:
                short.append(f"precision {m['gain_precision']:+.3f} < +{CLAIM2_PRECISION_GAIN:g}")
            return "; ".join(short)
        return ", ".join(parts)
    if c.number == 3:
        r = m["by_rule"]["skip"]
        f1_key = "region_b_f1_bayes" if "region_b_f1_bayes" in r else "region_f1_bayes"
        d_f1 = m.get("direct_region_b_f1", m.get("direct_region_f1"))
        return (f"wrongly freed {r['wrongly_free_bayes']} vs {m['direct_wrongly_free']}, "
                f"F1 at the faces {r[f1_key]:.3f} vs {d_f1:.3f}")
    return f"F1 {m['f1_bayes']:.3f} vs {m['f1_inverse']:.3f}, {m['gain_f1']:+.4f}"


def _cell(c) -> str:
    if not c.judged:
        return f"not judged ({_reason(c)})"
    return f"{'**holds**' if c.holds else '**fails**'} ({_reason(c)})"


def summary_line(claims) -> str:
    """One honest sentence: how many judged claims hold, and where each fails."""
    judged = [c for c in claims if c.judged]
    held = [c for c in judged if c.holds]
    parts = []
    for number in sorted({c.number for c in claims}):
        mine = [c for c in judged if c.number == number]
        if not mine:
            continue
        fails = [_run_label(c) for c in mine if not c.holds]
        name = _CLAIM_NAMES[number].split(": ")[-1]
        what = f"claim {number} ({name})" if number != 4 else name
        if not fails:
            parts.append(f"{what} holds on all {len(mine)} runs")
        else:
            parts.append(f"{what} holds on {len(mine) - len(fails)} of {len(mine)} and fails in "
                         + ", ".join(fails))
    return (f"**{len(held)} of {len(judged)} judged claims hold** "
            f"({len(claims) - len(judged)} not judged): " + "; ".join(parts) + ".")


def write_world_figures(fig_dir, res: PaperResult) -> None:
    """The maps of the worlds and the drift runs, one PNG per world, the drift grid, the loop."""
    w = res.worlds
    for run in w.worlds:
        plot_runs(fig_dir / f"world_{run.world}.png",
                  [(run, "direct", "direct"), (run, "inverse", "fixed inverse model"),
                   (run, "bayes", "paper's model (Bayes)")],
                  title=f"{run.world}: seed {run.seed}, {run.scans} scans, trained corrector, "
                        "exact odometry")
    if w.drift:
        levels = []
        for r in w.drift:
            if (r.odom_scale, r.odom_drift_deg_per_m) not in levels:
                levels.append((r.odom_scale, r.odom_drift_deg_per_m))
        poses = list(dict.fromkeys(r.pose for r in w.drift))
        panels = [(r, "bayes", f"{_drift_label(r.odom_scale, r.odom_drift_deg_per_m)}, {r.pose}")
                  for r in w.drift]
        plot_runs(fig_dir / "drift_maps.png", panels, columns=len(poses), panel_width_in=3.6,
                  title="Lecture room with drifting odometry: Bayesian maps by pose source "
                        "(green: true path, red: the map's poses)")
    if w.loop:
        plot_runs(fig_dir / "loop_ring.png",
                  [(r, "bayes", f"{r.pose}" + (" (before)" if r.pose != "slam" else " (after)"))
                   for r in w.loop], panel_width_in=4.6,
                  title=f"{LOOP_WORLD}, odometry {_drift_label(*LOOP_DRIFT)}: before and after "
                        "the loop is closed (green: true path, red: the map's poses)")


def worlds_markdown(res: PaperResult, rel: str, link=None) -> list:
    """The Markdown lines of the worlds and drift sections (``link(text, target)``: a link to
    a project document, :func:`.markdown.doc_link`)."""
    link = link or (lambda text, target: text)
    w = res.worlds
    L: list = []
    add = L.append
    every = list(res.claims) + w.claims()  # the lecture room's three, then the rest
    if w.worlds or w.lecture_room:
        add("## The claims on every bundled world")
        add("")
        add("Each world of `resources/worlds` (" + link("worlds.md", "docs/worlds.md")
            + f") is simulated at report time with seed {WORLD_SEED} and its standard run "
            f"(`irmap simulate --world W --log RUN --seed {WORLD_SEED}`"
            + (f", at most {w.plan.scans} scans" if w.plan.scans else "")
            + "), exact odometry, and mapped with the corrector trained above (the same "
            "scanner); the maps are scored against the world's ground truth seen from the run's "
            "true poses, at the one-cell tolerance. The lecture room's row is the bundled run "
            "above (its claim 1 on the held-out calibration run). Per world: **claim 1** on the "
            "run's own readings, each compared with the true distance along its beam (cast in "
            "the world from the true pose at the beam's time within the sweep), binned by true "
            "distance in "
            f"{RANGE_BIN_CM:g} cm bins (the median error of a bin, as a calibration station's "
            f"mean; bins of at least {RANGE_BIN_MIN} readings; beams on glossy or glass surfaces "
            f"and readings more than {RANGE_OUTLIER_CM:g} cm off, mirrored or grazing an edge, "
            "left out), by the held-out run's margins; **claim 2** by the lecture room's margin; "
            "**claim 3** where the world has glossy surfaces (`material: glossy`; glass is "
            "another material and is not judged here): the cells within 15 cm of a glossy "
            "segment are its face, and the cells within 60 cm that are not truly free are "
            "counted when classed free; **bayes ≥ inverse**: the paper's model at least as good "
            "in F1 as the fixed inverse model one would use otherwise. Nothing is tuned per "
            "world: a claim that fails is reported as failing.")
        add("")
        add(summary_line(every))
        add("")
        rows = {}
        for c in every:
            rows.setdefault(_run_label(c), {})[c.number] = c
        numbers = (1, 2, 3, 4)
        add("| run | " + " | ".join(_CLAIM_NAMES[n] for n in numbers) + " |")
        add("|---|" + "|".join("---" for _ in numbers) + "|")
        for label, by in rows.items():
            add(f"| {label} | " + " | ".join(_cell(by[n]) if n in by else "—" for n in numbers)
                + " |")
        add("")
        add(f"Margins: claim 1, corrected RMS < 33 % and maximum < 50 % of raw; claim 2, F1 and "
            f"precision each ≥ +{CLAIM2_F1_GAIN:g} over direct; claim 3, fewer cells wrongly "
            "freed than direct and an F1 at the glossy faces at least as high (no_return = skip); "
            "bayes ≥ inverse, F1(bayes) − F1(inverse) ≥ 0.")
        add("")
        for run in w.worlds:
            add(f"### `{run.world}`")
            add("")
            add(f"![{run.world}]({rel}/world_{run.world}.png)")
            add("")
            rows2 = [[k, f"{m.scores['precision']:.3f}", f"{m.scores['recall']:.3f}",
                      f"{m.scores['f1']:.3f}", f"{m.f1_exact:.3f}",
                      f"{m.scores['surface_free_rate']:.1%}"]
                     for k, m in run.maps.items()]
            add("| map | precision | recall | F1 | exact F1 | holes |")
            add("|---|---|---|---|---|---|")
            for r in rows2:
                add("| " + " | ".join(r) + " |")
            add("")
            for c in run.claims:
                add(f"- {_CLAIM_NAMES[c.number]}: {c.line}")
            add("")
    if w.drift or w.loop:
        add("## Under drifting odometry")
        add("")
        add(f"The lecture room simulated with seed {DRIFT_SEED} and the virtual robot's odometry "
            "made wrong (`irmap simulate --odom-scale FRACTION --odom-drift DEG_PER_M`: distance "
            "read too long, heading drifting counter-clockwise), mapped with the paper's model "
            "and the trained corrector at the poses of each pose source (`--pose`, "
            + link("pose.md", "docs/pose.md")
            + "): the odometry as logged, scan-to-map matching (`match`), matching and loop "
            "closure (`slam`). F1 against the truth seen from the true poses; APE (RMSE, "
            "unaligned) and RPE (per metre) against the true poses, with `evo`.")
        add("")
        if w.drift:
            add(f"![Drift]({rel}/drift_maps.png)")
            add("")
            add("| odometry error | pose | precision | recall | F1 | APE (cm) | RPE (%) |")
            add("|---|---|---|---|---|---|---|")
            for r in w.drift:
                add(f"| {_drift_label(r.odom_scale, r.odom_drift_deg_per_m)} | {r.pose} | "
                    + _score_cells(r) + " |")
            add("")
            add(_drift_comment(w.drift))
            add("")
        j = w.drift_judged
        if j is not None:
            add(f"The claims judged again on the drifting run, {_drift_label(*JUDGED_DRIFT)}, "
                f"with `{JUDGED_DRIFT_POSE}` poses (claim 3 at cabinet B, as above; claim 1 on "
                "the run's readings, which the poses do not change):")
            add("")
            for c in j.claims:
                add(f"- {_CLAIM_NAMES[c.number]}: {c.line}")
            add("")
        if w.loop:
            add(f"### The loop: `{LOOP_WORLD}`, odometry {_drift_label(*LOOP_DRIFT)}")
            add("")
            add(f"![Loop]({rel}/loop_ring.png)")
            add("")
            add(_loop_comment(w.loop, w.plan.scans is None))
            add("")
            add("| pose | precision | recall | F1 | APE (cm) | RPE (%) |")
            add("|---|---|---|---|---|---|")
            for r in w.loop:
                add(f"| {r.pose} | " + _score_cells(r) + " |")
            add("")
    return L


def _score_cells(r) -> str:
    m = r.maps["bayes"].scores
    ape, rpe = r.trajectory["ape_rmse_cm"], r.trajectory["rpe_percent"]
    return (f"{m['precision']:.3f} | {m['recall']:.3f} | {m['f1']:.3f} | "
            + ("—" if ape is None else f"{ape:.1f}") + " | " + ("—" if rpe is None else f"{rpe:.2f}"))


def _f1(r) -> float:
    return r.maps["bayes"].scores["f1"]


def _same_poses(a, b) -> bool:
    return a.poses.shape == b.poses.shape and bool(np.allclose(a.poses, b.poses, atol=1e-6))


def _drift_comment(runs) -> str:
    """What the drift table shows, from its numbers."""
    by = {(r.odom_scale, r.odom_drift_deg_per_m, r.pose): r for r in runs}
    levels = list(dict.fromkeys((r.odom_scale, r.odom_drift_deg_per_m) for r in runs))
    text = []
    exact = levels[0] if levels and levels[0] == (0.0, 0.0) else None
    if exact and (0.0, 0.0, "odometry") in by and (0.0, 0.0, "match") in by:
        o, m = by[(0.0, 0.0, "odometry")], by[(0.0, 0.0, "match")]
        text.append(f"With exact odometry, matching maps with F1 {_f1(m):.3f} against "
                    f"{_f1(o):.3f} at the odometry's poses ({_f1(m) - _f1(o):+.3f}; APE "
                    f"{m.trajectory['ape_rmse_cm'] or 0:.1f} cm): the matcher's own pose error.")
    worst = levels[-1] if levels else None
    if worst and worst != (0.0, 0.0) and (*worst, "odometry") in by and (*worst, "match") in by:
        o, m = by[(*worst, "odometry")], by[(*worst, "match")]
        text.append(f"At {_drift_label(*worst)} the odometry's map falls to F1 {_f1(o):.3f} "
                    f"(APE {o.trajectory['ape_rmse_cm'] or 0:.1f} cm) and matching holds "
                    f"{_f1(m):.3f} (APE {m.trajectory['ape_rmse_cm'] or 0:.1f} cm).")
    slam = [lv for lv in levels if (*lv, "slam") in by]
    if slam and not all(_same_poses(by[(*lv, "match")], by[(*lv, "slam")]) for lv in slam
                        if (*lv, "match") in by):
        def at(lv):
            f1 = f"{_f1(by[(*lv, 'slam')]):.3f}"
            if lv != (0.0, 0.0):
                return f"{f1} at {_drift_label(*lv)}"
            own = by.get((*lv, "odometry"))
            return f"{f1} on exact odometry" + (f" (the odometry's own {_f1(own):.3f})" if own else "")
        parts = [at(lv) for lv in slam]
        text.append("`slam` (the odometry's errors fitted over the whole run against the tracked poses, "
                    "loop closures where found, the run mapped again) maps with F1 "
                    + (", ".join(parts[:-1]) + " and " + parts[-1] if len(parts) > 1 else parts[0]) + ".")
    same = [lv for lv in levels if (*lv, "match") in by and (*lv, "slam") in by
            and _same_poses(by[(*lv, "match")], by[(*lv, "slam")])]
    if same:
        where = ("every level" if len(same) == len(levels) else
                 "; ".join(_drift_label(*lv) for lv in same))
        text.append(f"`slam` gives the same poses as `match` at {where}: no loop closure was "
                    "accepted on this run.")
    return " ".join(text)


def _loop_comment(runs, full: bool) -> str:
    by = {r.pose: r for r in runs}
    text = ["Driven once round the ring and on past its start." if full else
            "A shortened run (`--scans`): the robot does not come round the ring."]
    if "odometry" in by:
        o = by["odometry"]
        text.append(f"The drifting odometry's map: F1 {_f1(o):.3f}, APE "
                    f"{o.trajectory['ape_rmse_cm'] or 0:.1f} cm"
                    + (" (the walls seen again at the end do not meet those seen at the start: "
                       "a doubled map)." if full else "."))
    if "match" in by and "slam" in by:
        m, s = by["match"], by["slam"]
        text.append(f"Matching alone: F1 {_f1(m):.3f}, APE {m.trajectory['ape_rmse_cm'] or 0:.1f} "
                    f"cm; with loop closure (`slam`, the pose graph optimised and the run mapped "
                    f"again at its poses): F1 {_f1(s):.3f}, APE "
                    f"{s.trajectory['ape_rmse_cm'] or 0:.1f} cm"
                    + (" — the same poses: no loop closure was accepted." if _same_poses(m, s)
                       else "."))
    return " ".join(text)
