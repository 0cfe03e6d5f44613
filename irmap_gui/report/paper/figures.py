"""The report's figures (Figs. 10–12, the close-up, cabinet B, the sweep) on matplotlib's Agg canvas."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from irmap_gui.report.calibration_figures import agg_figure, save_figure
from irmap_gui.report.paper.plan import ALTERNATIVE_NO_RETURN, BEHIND_CM, DEFAULT_NO_RETURN

if TYPE_CHECKING:
    from irmap_gui.report.paper.experiment import PaperResult


def _extent(frame) -> list:
    """imshow extent (left, right, bottom, top) in cm of a grid frame, cells as squares."""
    c = frame["cell_cm"]
    left = frame["x0_cm"] - c / 2
    top = frame["y0_cm"] + c / 2
    return [left, left + frame["cols"] * c, top - frame["rows"] * c, top]


def _view_box(res: PaperResult, margin_cm: float = 60.0):
    """(xmin, xmax, ymin, ymax) of the world's interior (or walls) plus a margin."""
    w = res.world
    if w is not None and "interior" in w.regions:
        pts = np.asarray(w.regions["interior"], dtype=float)
        xmin, ymin = pts.min(axis=0)
        xmax, ymax = pts.max(axis=0)
    elif w is not None:
        xmin, xmax, ymin, ymax = w.bounds_cm()
    else:
        xmin, xmax = res.poses[:, 0].min(), res.poses[:, 0].max()
        ymin, ymax = res.poses[:, 1].min(), res.poses[:, 1].max()
    return xmin - margin_cm, xmax + margin_cm, ymin - margin_cm, ymax + margin_cm


def _draw_regions(ax, world, names=("A", "B", "C")):
    if world is None:
        return
    for name in names:
        if name not in world.regions:
            continue
        pts = np.asarray(world.regions[name], dtype=float)
        closed = np.vstack([pts, pts[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="#1f77b4", lw=0.9, ls="--")
        ax.text(pts[:, 0].max() - 4, pts[:, 1].max() - 4, name, color="#1f77b4", fontsize=9,
                ha="right", va="top", weight="bold")


def plot_maps(path, res: PaperResult, left=("trained", "direct", DEFAULT_NO_RETURN),
              right=("trained", "bayes", DEFAULT_NO_RETURN)) -> Path:
    """Fig. 10 | Fig. 11 | Fig. 12: direct map, the robot's path, Bayesian map.

    Maps in the application's colours (:func:`~irmap_gui.core.render.render_map_rgb`:
    never-observed cells in the unknown colour); the path in the middle panel
    is drawn on the ground truth (black = occupied, white = truly free), and
    thin on both maps.
    """
    from irmap_gui.core.render import render_map_rgb

    fig = agg_figure((15.0, 4.9))
    axes = fig.subplots(1, 3, sharex=True, sharey=True)
    ext = _extent(res.grid_frame)
    xmin, xmax, ymin, ymax = _view_box(res)
    P = res.poses
    truth_rgb = np.full(res.truth.shape + (3,), 170, dtype=np.uint8)
    truth_rgb[res.truth.free] = 255
    truth_rgb[res.truth.occupied] = 0
    panels = [
        (res.map(*left), f"Fig. 10  direct mapping ({left[0]} corrector)"),
        (None, f"Fig. 11  the robot's path ({len(P)} scans) on the ground truth"),
        (res.map(*right), f"Fig. 12  Bayesian map, eqs. 7–12 ({right[0]} corrector)"),
    ]
    for ax, (run, title) in zip(axes, panels):
        if run is None:
            ax.imshow(truth_rgb, extent=ext, interpolation="nearest", origin="upper")
            ax.plot(P[:, 0], P[:, 1], color="#d62728", lw=1.6)
            ax.plot(P[0, 0], P[0, 1], "o", color="#2ca02c", ms=7, label="start / end")
            step = max(len(P) // 12, 1)
            for k in range(step, len(P) - 1, step):
                dx, dy = math.cos(P[k, 2]) * 25, math.sin(P[k, 2]) * 25
                ax.annotate("", (P[k, 0] + dx, P[k, 1] + dy), (P[k, 0], P[k, 1]),
                            arrowprops=dict(arrowstyle="->", color="#d62728", lw=1.2))
            ax.legend(loc="lower left", fontsize=8)
        else:
            if run.prob is None:
                raise ValueError("the result keeps no map grids (reproduce(keep_maps=True))")
            ax.imshow(render_map_rgb(run.prob, run.counts), extent=ext, interpolation="nearest",
                      origin="upper")
            ax.plot(P[:, 0], P[:, 1], color="#d62728", lw=0.6, alpha=0.6)
            ax.text(0.01, 0.01, f"F1 {run.scores['f1']:.3f} (exact cell {run.f1_exact:.3f}), "
                    f"holes {run.scores['surface_free_rate']:.1%}", transform=ax.transAxes,
                    fontsize=8, va="bottom", bbox=dict(fc="white", ec="0.7", alpha=0.9))
        _draw_regions(ax, res.world)
        ax.set_title(title, fontsize=10)
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
        ax.set_aspect("equal")
        ax.set_xlabel("x (cm)")
    axes[0].set_ylabel("y (cm)")
    return save_figure(fig, path)


def plot_map_zoom(path, res: PaperResult, *, runs, centre_cm=(870.0, -580.0), half_cm=230.0,
                  title="") -> Path:
    """A close-up of several maps round one point (application colours), with a colour bar."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap, Normalize

    from irmap_gui.core.render import colormap_lut, render_map_rgb

    fig = agg_figure((4.2 * len(runs) + 1.0, 4.9))
    axes = np.atleast_1d(fig.subplots(1, len(runs), sharex=True, sharey=True))
    ext = _extent(res.grid_frame)
    for ax, (key, label) in zip(axes, runs):
        run = res.map(*key)
        ax.imshow(render_map_rgb(run.prob, run.counts), extent=ext, interpolation="nearest",
                  origin="upper")
        ax.set_title(label, fontsize=9)
        ax.set_xlim(centre_cm[0] - half_cm, centre_cm[0] + half_cm)
        ax.set_ylim(centre_cm[1] - half_cm, centre_cm[1] + half_cm)
        ax.set_aspect("equal")
        ax.set_xlabel("x (cm)")
    axes[0].set_ylabel("y (cm)")
    cmap = ListedColormap(colormap_lut("irmap") / 255.0, name="irmap")
    bar = fig.colorbar(ScalarMappable(Normalize(0.0, 1.0), cmap), ax=list(axes), fraction=0.025, pad=0.02)
    bar.set_ticks([0.0, 0.5, 1.0], labels=["0 free", "0.5 unknown,\nnever observed", "1 occupied"])
    bar.set_label("p(occupied)")
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def plot_cabinet(path, res: PaperResult, runs) -> Path:
    """Claim 3: error pictures round cabinet B, one panel per map.

    Colours of :func:`~irmap_gui.core.evaluate.error_map_rgb` (black = occupied
    and right, red = occupied and wrong, blue = missed surface, white = free
    and right, orange = free but not truly free); region B and the band
    behind it outlined.
    """
    from irmap_gui.core.evaluate import error_map_rgb

    fig = agg_figure((3.3 * len(runs), 4.2))
    axes = np.atleast_1d(fig.subplots(1, len(runs), sharex=True, sharey=True))
    ext = _extent(res.grid_frame)
    poly = np.asarray(res.world.regions["B"], dtype=float)
    xmin, ymin = poly.min(axis=0)
    xmax, ymax = poly.max(axis=0)
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    half = max(xmax - xmin, ymax - ymin) / 2 + BEHIND_CM + 40
    ys, xs = np.nonzero(res.behind_mask)
    t = res.truth
    for ax, (key, label) in zip(axes, runs):
        run = res.map(*key)
        rgb = error_map_rgb(run.prob, t.occupied, t.observable, t.free)
        ax.imshow(rgb, extent=ext, interpolation="nearest", origin="upper")
        closed = np.vstack([poly, poly[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="#1f77b4", lw=1.2, ls="--")
        if len(xs):
            bx = t.x0_cm + xs * t.cell_cm
            by = t.y0_cm - ys * t.cell_cm
            c = t.cell_cm / 2
            ax.plot([bx.min() - c, bx.max() + c, bx.max() + c, bx.min() - c, bx.min() - c],
                    [by.min() - c, by.min() - c, by.max() + c, by.max() + c, by.min() - c],
                    color="#9467bd", lw=1.0, ls=":")
        cab = run.cabinet
        ax.set_title(f"{label}\nwrongly free {cab['wrongly_free']}, face recall "
                     f"{cab['face_recall']:.2f}", fontsize=8.5)
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x (cm)")
    axes[0].set_ylabel("y (cm)")
    fig.suptitle("Cabinet B (blue dashes: region B; purple dots: the band behind it). "
                 "Orange = classed free but not free", fontsize=9)
    return save_figure(fig, path)


def plot_sweep(path, res: PaperResult) -> Path:
    """Sensitivity of the Bayesian map (trained corrector) to α and R_max."""
    rows = res.sweep
    fig = agg_figure((13.5, 3.8))
    axes = fig.subplots(1, 3)
    r_maxes = sorted({r["r_max_cm"] for r in rows})
    measures = [("f1_exact", "exact-cell F1 (higher is better)"),
                ("surface_free_rate", "surface free rate, holes (lower is better)"),
                ("b_wrongly_free", "cells wrongly freed in/behind B")]
    for ax, (key, label) in zip(axes, measures):
        for k, rm in enumerate(r_maxes):
            sel = sorted((r for r in rows if r["r_max_cm"] == rm), key=lambda r: r["alpha"])
            a = [r["alpha"] for r in sel]
            ax.plot(a, [r[key] for r in sel], "o-", color=f"C{k}", ms=4, lw=1.3,
                    label=f"R_max {rm:g} cm, {DEFAULT_NO_RETURN}")
            ax.plot(a, [r[f"{key}_{ALTERNATIVE_NO_RETURN}"] for r in sel], "s--", color=f"C{k}",
                    ms=3, lw=1.0, alpha=0.8, label=f"R_max {rm:g} cm, {ALTERNATIVE_NO_RETURN}")
        ax.set_xscale("log")
        alphas = sorted({r["alpha"] for r in rows})
        ax.set_xticks(alphas, [f"{v:g}" for v in alphas])
        ax.minorticks_off()
        ax.set_xlabel("α (eq. 10)")
        ax.set_title(label, fontsize=9)
        ax.grid(True, alpha=0.3, which="both")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right center", fontsize=7.5)
    return save_figure(fig, path)


def _world_box(world, poses, margin_cm: float = 40.0):
    if world is not None and "interior" in world.regions:
        pts = np.asarray(world.regions["interior"], dtype=float)
        xmin, ymin = pts.min(axis=0)
        xmax, ymax = pts.max(axis=0)
    elif world is not None:
        xmin, xmax, ymin, ymax = world.bounds_cm()
    else:
        xmin, xmax = poses[:, 0].min(), poses[:, 0].max()
        ymin, ymax = poses[:, 1].min(), poses[:, 1].max()
    return xmin - margin_cm, xmax + margin_cm, ymin - margin_cm, ymax + margin_cm


def plot_runs(path, panels, *, columns: int | None = None, title: str = "",
              panel_width_in: float = 4.2) -> Path:
    """Maps of simulated runs side by side (application colours), one panel each.

    Parameters
    ----------
    panels : list of (WorldRun, map label, title)
        The run, which of its maps (``bayes``, ``direct``, ...) and the panel's title;
        each panel shows its F1 and, where the run's poses are not the odometry's
        or drift, its trajectory error, the true path (green) and the map poses (red).
    columns : int, optional
        Panels per row (default: all in one row).
    """
    from irmap_gui.core.render import render_map_rgb

    cols = columns or len(panels)
    rows = math.ceil(len(panels) / cols)
    run0 = panels[0][0]
    xmin, xmax, ymin, ymax = _world_box(run0.world_obj, run0.true_poses)
    aspect = (ymax - ymin) / max(xmax - xmin, 1.0)
    fig = agg_figure((panel_width_in * cols,
                      (panel_width_in - 0.35) * aspect * rows + 0.45 * rows + (0.35 if title else 0.1)))
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False)).ravel()
    for ax in axes[len(panels):]:
        ax.axis("off")
    for ax, (run, label, text) in zip(axes, panels):
        m = run.maps[label]
        if m.prob is None:
            raise ValueError("the run keeps no map grids (keep_maps=True)")
        ax.imshow(render_map_rgb(m.prob, m.counts), extent=_extent(run.frame),
                  interpolation="nearest", origin="upper")
        T, P = run.true_poses, run.poses
        moved = run.pose != "odometry" or run.odom_scale or run.odom_drift_deg_per_m
        if moved:
            ax.plot(T[:, 0], T[:, 1], color="#2ca02c", lw=0.7, alpha=0.8)
        ax.plot(P[:, 0], P[:, 1], color="#d62728", lw=0.6, alpha=0.6)
        note = f"F1 {m.scores['f1']:.3f}, precision {m.scores['precision']:.3f}"
        ape = run.trajectory.get("ape_rmse_cm")
        if moved and ape is not None:
            note += f"\nAPE {ape:.1f} cm"
        ax.text(0.01, 0.01, note, transform=ax.transAxes, fontsize=7.5, va="bottom",
                bbox=dict(fc="white", ec="0.7", alpha=0.9))
        ax.set_title(text, fontsize=9)
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)
