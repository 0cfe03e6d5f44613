"""The Markdown report of the experiment (``docs/paper-reproduction.md`` is its output)."""

from __future__ import annotations

import os
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from irmap_gui.atomic import atomic_write_text
from irmap_gui.core.spec import SIGMA_PAPER
from irmap_gui.report.paper.figures import plot_cabinet, plot_map_zoom, plot_maps, plot_sweep
from irmap_gui.report.paper.plan import (ALTERNATIVE_NO_RETURN, BEHIND_CM, CORRECTORS,
                                         DEFAULT_NO_RETURN, MAPPINGS, NO_RETURN_RULES)

if TYPE_CHECKING:
    from irmap_gui.report.paper.experiment import PaperResult


def _repo_root() -> Path | None:
    """The source checkout the package runs from, or None (an installed wheel has no docs/)."""
    root = Path(__file__).resolve().parents[3]
    return root if (root / "docs" / "mapping.md").is_file() else None


def doc_link(text: str, target: str, out_dir, root: Path | None = None) -> str:
    """A Markdown link to the repository file ``target`` (``docs/mapping.md#anchor``) from a
    report written in ``out_dir``.

    Relative inside the checkout (``mapping.md`` from ``docs/``), an absolute path outside it,
    so the link resolves wherever the report is; ``text`` alone when the file is not there
    (an installed package: a dead link would be worse than none).
    """
    path, _, anchor = target.partition("#")
    if root is None or not (root / path).is_file():
        return text
    out = Path(out_dir).resolve()
    dest = (root / path).resolve()
    try:
        out.relative_to(root.resolve())
        href = Path(os.path.relpath(dest, out)).as_posix()
    except ValueError:  # outside the checkout (or on another drive)
        href = dest.as_posix()
    href += f"#{anchor}" if anchor else ""
    return f"[{text}](<{href}>)" if " " in href else f"[{text}]({href})"


def _f(v, nd=3):
    return f"{v:.{nd}f}"


def _md_table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


_CORRECTOR_LABEL = {"trained": "trained (calibration run)", "published": "published (eq. 2)",
                    "raw": "raw (none)"}


def write_report(out_dir, res: PaperResult, *, name: str = "paper-reproduction",
                 command: str = "irmap paper --out docs") -> Path:
    """Write ``OUT/NAME.md`` and its figures in ``OUT/NAME/``.

    Parameters
    ----------
    out_dir : path-like
        Created if missing.
    res : PaperResult
        From :func:`reproduce` with ``keep_maps=True`` (and ``sweep=True`` for
        the sensitivity section).
    name : str
        Stem of the report and of its figure folder.
    command : str
        The command printed as the way to regenerate the report.

    Returns
    -------
    Path
        The Markdown file.
    """
    from irmap_gui.report.calibration_figures import write_calibration_figures

    out = Path(out_dir)
    fig_dir = out / name
    fig_dir.mkdir(parents=True, exist_ok=True)
    rel = name  # figures are linked relative to the report
    write_calibration_figures(fig_dir, res.calibration, holdout=res.holdout_table)
    plot_maps(fig_dir / "fig10_11_12_maps.png", res)
    plot_map_zoom(fig_dir / "maps_zoom.png", res, centre_cm=(900.0, -760.0), half_cm=190.0,
                  title="Close-up of box A and the south wall: the three mappings, trained corrector",
                  runs=[
        (("trained", "direct", DEFAULT_NO_RETURN), "direct"),
        (("trained", "inverse", DEFAULT_NO_RETURN), "fixed inverse model (OctoMap's 0.7 / 0.4)"),
        (("trained", "bayes", DEFAULT_NO_RETURN), "paper's model (Bayes, eqs. 7–12)"),
    ])
    plot_cabinet(fig_dir / "cabinet_b.png", res, [(("trained", "direct", DEFAULT_NO_RETURN), "direct")] + [
        (("trained", mapping, rule), f"{label}, no_return {rule}")
        for mapping, label in (("inverse", "inverse"), ("bayes", "paper's model"))
        for rule in NO_RETURN_RULES])
    if res.sweep:
        plot_sweep(fig_dir / "sweep_alpha_rmax.png", res)
    if res.worlds is not None:
        from irmap_gui.report.paper.markdown_worlds import write_world_figures

        write_world_figures(fig_dir, res)
    text = _markdown(res, rel, command, partial(doc_link, out_dir=out, root=_repo_root()))
    return atomic_write_text(out / f"{name}.md", text)


def _markdown(res: PaperResult, rel: str, command: str, link) -> str:
    c1, c2, c3 = res.claims
    e, ep, et = res.errors["trained"], res.errors["published"], res.errors_training
    a, b, c = res.sigma_coeffs
    pa, pb, pc = SIGMA_PAPER
    inp = res.inputs
    s = res.settings
    L = []
    add = L.append
    add("# Reproducing the paper's experiment")
    add("")
    add("This report is generated, figures and numbers, by one command from the bundled "
        "sample logs" + (" and runs of every bundled world simulated at report time with fixed "
                         "seeds" if res.worlds is not None else "") + ":")
    add("")
    add("```sh")
    add(command)
    add("```")
    add("")
    add(f"Inputs: the paper run `{Path(inp['run_log']).name}` ({inp['scans']} scans in world "
        f"`{inp['world']}`), the calibration run `{Path(inp['calibration_log']).name}` and the "
        f"held-out calibration run `{Path(inp['holdout_log']).name}` (see {link('sample_logs/README.md', 'sample_logs/README.md')}). "
        f"The corrector is trained with Levenberg–Marquardt, seed {inp['seed']}, "
        f"{inp['restarts']} restarts; the same logs and seed give the same numbers. Mapper "
        f"settings unless a table says otherwise: α = {s['alpha']:g}, R_max = "
        f"{s['r_max_cm']:g} cm, {s['cell_cm']:g} cm cells, no_return = {s['no_return']}, eq. 1 "
        "fitted from the calibration run. The measures are those of `irmap evaluate`, defined in "
        f"{link('evaluation.md', 'docs/evaluation.md')}.")
    add("")
    if inp.get("deskew"):
        add("Every beam is mapped from the sensor's pose at its own moment of the sweep "
            "(`--deskew on`, the app's default), which the paper does not do: these are the "
            "claims judged as the app maps, not as the paper did (see "
            f"{link('mapping.md', 'docs/mapping.md')}, *Deskew*).")
    else:
        add("Every scan is mapped from one pose, as in the paper. The app maps each beam from "
            "its own moment of the sweep by default (`MapperSettings.deskew`); `irmap paper "
            "--deskew on` judges the claims that way, and "
            f"{link('mapping.md', 'docs/mapping.md')} (*Deskew*) gives both sets of verdicts.")
    if inp.get("trained_corrector") != "trained" or inp.get("model_changes"):
        add("")
        add(f"**This run used a substituted piece** (corrector: {inp['trained_corrector']}, model "
            f"changes: {inp['model_changes']}); its verdicts are not those of the project.")
    add("")
    add("**The virtual scanner's nonlinearity is the inverse of the paper's published network** "
        "(eq. 2): the simulator makes its raw readings by inverting that network, so the "
        "published network corrects the bundled logs by construction. Claim 1 is therefore shown "
        "with a corrector *trained from the calibration run* and measured on a *held-out run* at "
        "distances it never saw (15, 25, …, 295 cm against 10, 20, …, 300 cm), and every map is "
        "made with that trained corrector unless a table says otherwise.")
    add("")
    add("## Verdicts")
    add("")
    for cl in res.claims:
        add(f"{cl.number}. **{cl.title}** {cl.line}  ")
        add(f"   *Margin:* {cl.margin}.")
    add("")
    if res.worlds is not None:
        from irmap_gui.report.paper.markdown_worlds import summary_line

        add("These are the verdicts on the lecture room's bundled run, as the paper ran it. "
            "With every bundled world and drifting odometry, simulated at report time "
            "([the claims on every bundled world](#the-claims-on-every-bundled-world), [under "
            "drifting odometry](#under-drifting-odometry)): "
            + summary_line(list(res.claims) + res.worlds.claims()))
        add("")

    add("## Calibration: Figs. 3(a), 3(b), 3(c) and 6")
    add("")
    add(f"![Fig. 3(a)]({rel}/fig3a_distance.png) ![Fig. 3(b)]({rel}/fig3b_distribution.png)")
    add("")
    add(f"![Fig. 3(c)]({rel}/fig3c_sigma.png) ![Fig. 6]({rel}/fig6_correction.png)")
    add("")
    add("Eq. 1, σ(d) = a d² + b d + c (cm), fitted by least squares to the stations' standard "
        "deviations against their mean readings:")
    add("")
    from irmap_gui.core.calibration_run import sigma_agreement

    add(_md_table(["", "a", "b", "c", "σ(10 cm)", "σ(200 cm)", "σ(300 cm)"], [
        ["fitted (calibration run)", f"{a:.6f}", f"{b:.5f}", f"{c:.4f}",
         *(f"{a * d * d + b * d + c:.2f}" for d in (10, 200, 300))],
        ["paper", f"{pa:.6f}", f"{pb:.5f}", f"{pc:.4f}",
         *(f"{pa * d * d + pb * d + pc:.2f}" for d in (10, 200, 300))],
    ]))
    add("")
    add(f"The two curves differ by at most {sigma_agreement(res.sigma_coeffs):.2f} cm over "
        "10–300 cm.")
    add("")
    add("## Claim 1: the NN correction reduces the nonlinearity error")
    add("")
    add("Error of the station means against the true distance (cm):")
    add("")
    add(_md_table(["stations", "raw RMS", "raw max", "corrected RMS", "corrected max"], [
        [f"training run ({et['n_stations']}), trained corrector", _f(et["raw_rms_cm"], 2),
         _f(et["raw_max_cm"], 2), _f(et["corrected_rms_cm"], 2), _f(et["corrected_max_cm"], 2)],
        [f"**held-out run ({e['n_stations']}), trained corrector**", _f(e["raw_rms_cm"], 2),
         _f(e["raw_max_cm"], 2), f"**{_f(e['corrected_rms_cm'], 2)}**",
         f"**{_f(e['corrected_max_cm'], 2)}**"],
        [f"held-out run ({ep['n_stations']}), published network", _f(ep["raw_rms_cm"], 2),
         _f(ep["raw_max_cm"], 2), _f(ep["corrected_rms_cm"], 2), _f(ep["corrected_max_cm"], 2)],
    ]))
    add("")
    add(f"{c1.line} The published network's row is a check of the simulator, not evidence: it "
        "corrects the virtual scanner by construction, up to the noise of the station means. "
        f"Fig. 6 above shows both runs; [the correction each network applies]({rel}/"
        f"corrector_curves.png) and [the training loss]({rel}/training_loss.png) are beside it.")
    add("")
    add("## Claim 2: probabilistic processing against direct mapping (Figs. 10–12)")
    add("")
    add(f"![Figs. 10, 11 and 12]({rel}/fig10_11_12_maps.png)")
    add("")
    add(f"![Close-up of box A and the south wall]({rel}/maps_zoom.png)")
    add("")
    add("Close-up of box A and the room's south wall (trained corrector): direct mapping (left) "
        "keeps every reading, so the random error of the readings stays in the map as a thick, "
        "ragged band of occupied cells with stray hits in front of the wall; the fixed inverse "
        "model (middle) draws a thinner but speckled wall, the paper's model (right) a thin solid "
        "one.")
    add("")
    add(f"Map quality against the ground truth, all {inp['scans']} scans, no_return = "
        f"{DEFAULT_NO_RETURN} (the mapper's default). F1, precision and recall at the one-cell "
        "tolerance of `irmap evaluate`; *exact F1* at zero tolerance; *holes* = surface free rate "
        "(observed wall and obstacle cells classed free; lower is better).")
    add("")
    rows = []
    for name in CORRECTORS:
        for mapping in MAPPINGS:
            m = res.map(name, mapping)
            sc = m.scores
            bold = name == "trained" and mapping in ("bayes", "direct")
            f1, prec = _f(sc["f1"]), _f(sc["precision"])
            if bold:
                f1, prec = f"**{f1}**", f"**{prec}**"
            rows.append([_CORRECTOR_LABEL[name], mapping, prec, _f(sc["recall"]), f1,
                         _f(m.f1_exact), _f(sc["free_accuracy"]), _f(sc["coverage"]),
                         f"{sc['surface_free_rate']:.1%}"])
    add(_md_table(["corrector", "mapping", "precision", "recall", "F1", "exact F1",
                   "free accuracy", "coverage", "holes"], rows))
    add("")
    add(f"{c2.line}")
    add("")
    inv = res.map("trained", "inverse")
    b, d = res.map("trained", "bayes"), res.map("trained", "direct")
    if (d.scores["f1"] <= inv.scores["f1"] <= b.scores["f1"]
            and d.scores["precision"] <= inv.scores["precision"] <= b.scores["precision"]):
        inverse_note = ("The fixed inverse model (OctoMap's hit 0.7 / miss 0.4), what one would use "
                        f"otherwise, lies between the two in F1 ({inv.scores['f1']:.3f}) and "
                        f"precision ({inv.scores['precision']:.3f}), with exact-cell F1 "
                        f"{inv.f1_exact:.3f} and {inv.scores['surface_free_rate']:.1%} holes.")
    else:
        inverse_note = (f"The fixed inverse model (OctoMap's hit 0.7 / miss 0.4) scores F1 "
                        f"{inv.scores['f1']:.3f}, precision {inv.scores['precision']:.3f}, exact-cell "
                        f"F1 {inv.f1_exact:.3f} and {inv.scores['surface_free_rate']:.1%} holes.")
    add("What direct mapping is here, and why the margin is on F1 and precision: direct mapping "
        "plots every corrected reading (the end-point cell is set occupied and stays so) and lets "
        "a crossing beam free only the cells no reading has marked ("
        f"{link('mapping.md', 'docs/mapping.md#the-three-mappings')}). The random error of each reading (σ(200 cm) ≈ 4.4 cm, about a cell) "
        "therefore stays in the map as stray occupied cells around the surfaces, the "
        "speckle of the paper's Fig. 10 (\"the influence due to the random error of sensor "
        "reading is not removed\"), and precision counts it even at the one-cell tolerance; for "
        "the same reason direct mapping leaves few holes, since it never erases a hit, so the "
        "holes no longer measure the speckle and are reported, not judged. The paper's model "
        "weighs each reading with eq. 9's σ(d), and the beams that pass a stray hit outvote it. "
        f"{inverse_note}")
    add("")
    loss = {m: res.map("trained", m).scores["f1"] - res.map("raw", m).scores["f1"] for m in MAPPINGS}
    lose = [m for m in MAPPINGS if loss[m] > 0]
    gain = [m for m in MAPPINGS if loss[m] <= 0]
    text = ""
    if lose:
        text += ("Without any correction " + " and ".join(f"the {m} map loses {loss[m]:.2f}"
                                                        for m in lose)
                 + " in F1 (one-cell tolerance): the raw sensor reads up to about 15 cm long "
                 "around 2 m, so walls land several cells too far.")
    if gain:
        text += (" " if text else "") + " ".join(
            f"The {m} map scores F1 {res.map('raw', m).scores['f1']:.3f} raw against "
            f"{res.map('trained', m).scores['f1']:.3f} corrected:" for m in gain)
        if gain == ["direct"]:
            text += (" it keeps every reading, and raw readings that land too far lie inside the "
                     "solid walls, which the ground truth counts as occupied; the benefit of the "
                     "correction shows in the mappings that weigh the readings (and claim 1 "
                     "measures the range error itself).")
    add(text)
    add("")
    add("## Claim 3: robustness to specular reflection at cabinet B")
    add("")
    add(f"![Cabinet B]({rel}/cabinet_b.png)")
    add("")
    dm = res.map("trained", "direct")
    dc = dm.cabinet
    add(f"Definitions (trained corrector): the **face** is the {dc['face_cells']} observable cells "
        "of the world's region B (cells a noise-free scan from the run's poses hits: the cabinet's "
        "face); **face recall** is the fraction of them with a classed-occupied cell (p ≥ 0.65) "
        "within one cell. **Region B precision, F1** are `irmap evaluate`'s scores over region "
        "B's cells (one-cell tolerance): precision falls with phantom occupied cells, F1 weighs "
        "them against the face cells found. **Wrongly freed** counts the cells of region B and "
        f"of a band {BEHIND_CM:g} cm deep behind it (beyond B's far side, away from the robot's "
        "path) that are classed free (p ≤ 0.35) but are not truly free: inside the cabinet, the "
        f"wall behind it, or outside the room ({dc['not_free_cells']} such cells). The paper does "
        "not say what a beam without a return does; the mapper offers `no_return = skip` (its "
        "default: no evidence) and `pass` (the beam passed every cell up to R_max), so both are "
        "shown.")
    add("")
    rows = []
    for mapping in MAPPINGS:
        for rule in NO_RETURN_RULES:
            try:
                m = res.map("trained", mapping, rule)
            except KeyError:
                continue
            cb, rb = m.cabinet, m.scores["regions"]["B"]
            label = "(ignores them)" if mapping == "direct" else (
                f"{rule} (default)" if rule == DEFAULT_NO_RETURN else rule)
            rows.append([mapping, label,
                         f"{cb['face_recall']:.3f} ({cb['face_recalled']}/{cb['face_cells']})",
                         _f(rb["precision"]), _f(rb["f1"]),
                         cb["wrongly_free"], cb["wrongly_free_in_b"], cb["wrongly_free_behind"],
                         _f(rb["free_accuracy"])])
    add(_md_table(["mapping", "no return", "face recall", "region B precision", "region B F1",
                   "wrongly freed", "in B", "behind B", "region B free accuracy"], rows))
    add("")
    add(f"{c3.line}")
    add("")
    by_rule = c3.measured["by_rule"]
    bd = res.map("trained", "bayes", DEFAULT_NO_RETURN)
    ba = res.map("trained", "bayes", ALTERNATIVE_NO_RETURN)
    if by_rule[DEFAULT_NO_RETURN]["holds"] and not by_rule[ALTERNATIVE_NO_RETURN]["holds"]:
        add("What the pictures show: the glossy face loses beams (no return) and mirrors others into "
            "long returns. With `pass`, every lost beam is evidence that the beam travelled up to "
            "R_max through the cabinet, and the cabinet's inside and the wall behind it turn orange "
            "(free) in both probabilistic maps; with `skip` the lost beams are not evidence, the "
            "cabinet's face stays occupied and what is behind it stays unknown. Direct mapping also "
            "ignores beams without a return and never erases a hit, so it finds the most face cells "
            f"({dc['face_recalled']} of {dc['face_cells']}, against {bd.cabinet['face_recalled']}); "
            "but it plots the noisy readings as well, occupied cells where there is nothing (red, "
            "in front of the face and of the wall beside it; region B precision "
            f"{dm.scores['regions']['B']['precision']:.3f} against "
            f"{bd.scores['regions']['B']['precision']:.3f}), and its crossing beams "
            f"free the unmarked cells they pass ({dc['wrongly_free']} wrongly freed). Face recall "
            "alone is therefore not the margin: a mapping that never erases a hit finds the most "
            "face cells by construction. So the paper's model is robust to specular loss when a "
            "missing return is not read as free space, which is why `skip` is the mapper's "
            "default; `pass` (`irmap evaluate --no-return pass`, "
            "`MapperSettings(no_return=\"pass\")`) carves free space where beams find nothing "
            f"within R_max (coverage {ba.scores['coverage']:.3f} against "
            f"{bd.scores['coverage']:.3f}) and suits rooms without glossy surfaces.")
        add("")
    else:
        add("The pictures above show, per map, which cells of the cabinet and behind it are "
            "classed free (orange), which are occupied where nothing is (red) and which face cells "
            "are missed (blue).")
        add("")
    add(f"The band behind B has a fixed depth of {BEHIND_CM:g} cm; where lost beams clear "
        "further (no_return = pass), the count is a lower bound.")
    add("")
    if res.sweep:
        alt = ALTERNATIVE_NO_RETURN
        add("## Sensitivity to α and R_max")
        add("")
        add(f"![Sweep]({rel}/sweep_alpha_rmax.png)")
        add("")
        add("The paper's model with the trained corrector; each cell of the table is "
            f"*no_return = {DEFAULT_NO_RETURN} (default) / {alt}*. *Wrongly freed B* is claim 3's "
            "count.")
        add("")
        rows = []
        for r in res.sweep:
            rows.append([f"{r['alpha']:g}", f"{r['r_max_cm']:g}",
                         f"{r['f1']:.3f} / {r['f1_' + alt]:.3f}",
                         f"{r['f1_exact']:.3f} / {r['f1_exact_' + alt]:.3f}",
                         f"{r['free_accuracy']:.3f} / {r['free_accuracy_' + alt]:.3f}",
                         f"{r['coverage']:.3f} / {r['coverage_' + alt]:.3f}",
                         f"{r['surface_free_rate']:.1%} / {r['surface_free_rate_' + alt]:.1%}",
                         f"{r['b_wrongly_free']} / {r['b_wrongly_free_' + alt]}"])
        add(_md_table(["α", "R_max (cm)", "F1", "exact F1", "free accuracy", "coverage", "holes",
                       "wrongly freed B"], rows))
        add("")
        add(_sweep_comment(res))
        add("")
    if res.worlds is not None:
        from irmap_gui.report.paper.markdown_worlds import worlds_markdown

        L.extend(worlds_markdown(res, rel, link))
    add("## How to read and rerun")
    add("")
    add(f"- `{command}` rewrites this file and `{rel}/`; `irmap paper --json` prints the numbers "
        "and verdicts without drawing (each claim with its `world`, `pose`, `odom_scale`, "
        "`odom_drift_deg_per_m` and `judged`); the exit status is 1 when a judged claim does "
        "not hold on any world; `--seed`, `--restarts`, `--no-sweep`, and `--run`, "
        "`--calibration-run`, `--holdout-run` for other logs (a run in another world needs a "
        "region `B`); `--worlds NAMES` (or `none`), `--scans N` and `--no-drift` limit the "
        "runs beyond the lecture room.")
    add("- Map colours are the application's (`core/render.py`); error pictures use the colours "
        f"of {link('evaluation.md', 'docs/evaluation.md#error-pictures')}.")
    add("- `tests/cli/test_paper.py` runs the same pipeline on the bundled logs and fails when a "
        "claim stops holding by its margin, and checks that a broken pipeline (no correction; "
        "false stops almost as likely as detections, α = 0.95) is reported as not holding"
        + ("; `tests/report/test_paper_worlds.py` judges the worlds and the drift on short runs "
           "and checks that a failing judged claim on any world makes the exit status 1."
           if res.worlds is not None else "."))
    add("")
    return "\n".join(L)


def _sweep_comment(res: PaperResult) -> str:
    rows = res.sweep
    r_maxes = sorted({r["r_max_cm"] for r in rows})
    spread = max(max(r["f1_exact"] for r in rows if r["r_max_cm"] == rm)
                 - min(r["f1_exact"] for r in rows if r["r_max_cm"] == rm) for rm in r_maxes)
    by_rmax = ", ".join(
        f"{np.mean([r['f1_exact'] for r in rows if r['r_max_cm'] == rm]):.3f} at {rm:g} cm"
        for rm in r_maxes)
    alphas = sorted({r["alpha"] for r in rows})
    return (f"Over α = {alphas[0]:g}–{alphas[-1]:g} the exact-cell F1 changes by at most "
            f"{spread:.3f} at a given R_max: the map is not sensitive to α in this range. R_max "
            f"matters far more (mean exact-cell F1 {by_rmax}): a corrected reading at or beyond "
            "R_max counts as no return, so an R_max below the sensor's 300 cm throws away the far "
            "walls (lower recall and coverage; with no_return = skip such beams say nothing at "
            "all, hence a much lower coverage than with pass). R_max also sets how far lost beams clear "
            "behind cabinet B with no_return = pass.")
