"""The paper's calibration figures as PNGs: Fig. 3(a), 3(b), 3(c) and Fig. 6.

Qt-free: figures are drawn on matplotlib's Agg canvas through
:class:`matplotlib.figure.Figure` (no pyplot, no global backend state), so
they can be made from a worker thread or a headless command.

* :func:`plot_distance_measurement` — Fig. 3(a), mean reading against true
  distance with the ideal line;
* :func:`plot_distribution` — Fig. 3(b), the readings at one station with
  their Gaussian fit;
* :func:`plot_sigma` — Fig. 3(c), standard deviation against mean measured
  distance with the fitted second-order polynomial beside the paper's eq. 1;
* :func:`plot_correction` — Fig. 6, corrected against true distance with RMS
  and maximum error before and after (and the held-out run, when given);
* :func:`plot_corrector_curves` — the correction each network applies
  against the raw reading (trained beside the published one);
* :func:`plot_training` — the training loss of the chosen restart;
* :func:`write_calibration_figures` — all of them into a folder.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from irmap_gui.core.spec import SIGMA_PAPER, sigma_cm

_DPI = 110
_SIZE = (6.4, 4.8)


def agg_figure(size=_SIZE):
    """An Agg-backed figure of ``size`` (width, height) in inches; no pyplot state."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path) -> Path:
    """Write ``fig`` as a PNG at ``path``, making its folder if needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def _poly_label(coeffs) -> str:
    a, b, c = coeffs
    return f"{a:.4g} d² {'−' if b < 0 else '+'} {abs(b):.4g} d {'−' if c < 0 else '+'} {abs(c):.4g}"


def plot_distance_measurement(path, table, *, title="Fig. 3(a) Distance measurement") -> Path:
    """Fig. 3(a): mean raw reading (± one std) against true distance, and y = x.

    Parameters
    ----------
    path : str or Path
        PNG to write.
    table : CalibrationTable
    """
    fig = agg_figure()
    fig.set_size_inches(5.6, 5.4)  # square axes (equal aspect) without wide margins
    ax = fig.add_subplot()
    d = table.distances_cm
    hi = float(max(d.max(), table.means_cm.max())) * 1.04
    ax.plot([0, hi], [0, hi], color="0.55", lw=1, ls="--", label="ideal (reading = true)")
    ax.errorbar(d, table.means_cm, yerr=table.stds_cm, fmt="o", ms=4, capsize=2,
                color="C0", label="mean reading ± 1 std")
    ax.set_xlim(0, hi)
    ax.set_ylim(0, hi)
    ax.set_aspect("equal")
    ax.set_xlabel("true distance (cm)")
    ax.set_ylabel("measured distance (cm)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left")
    err = table.means_cm - d
    ax.text(0.98, 0.03,
            f"{len(table)} stations, {int(np.median(table.counts))} readings each (median)\n"
            f"raw error: RMS {np.sqrt(np.mean(err**2)):.2f} cm, "
            f"max {np.max(np.abs(err)):.2f} cm",
            transform=ax.transAxes, ha="right", va="bottom", fontsize=8,
            bbox=dict(boxstyle="round", fc="white", ec="0.8"))
    return save_figure(fig, path)


def plot_distribution(path, readings_cm, true_cm, *,
                      title=None) -> Path:
    """Fig. 3(b): histogram of one station's readings with the fitted Gaussian.

    Parameters
    ----------
    path : str or Path
    readings_cm : (K,) array_like
        Raw readings of the station, NaN = no return (left out, counted).
    true_cm : float
        The station's plate distance.
    """
    r = np.asarray(readings_cm, dtype=float)
    v = r[np.isfinite(r)]
    fig = agg_figure()
    ax = fig.add_subplot()
    if v.size < 2:
        ax.text(0.5, 0.5, "fewer than 2 valid readings", ha="center", transform=ax.transAxes)
        return save_figure(fig, path)
    mean, std = float(v.mean()), float(v.std(ddof=1))
    n_bins = int(np.clip(np.sqrt(v.size) * 1.5, 8, 40))
    ax.hist(v, bins=n_bins, density=True, color="C0", alpha=0.6, edgecolor="white",
            label=f"{v.size} readings")
    span = max(4 * std, 1e-6)
    x = np.linspace(mean - span, mean + span, 300)
    if std > 0:
        ax.plot(x, np.exp(-0.5 * ((x - mean) / std) ** 2) / (std * math.sqrt(2 * math.pi)),
                color="C3", lw=2, label=f"Gaussian fit: μ = {mean:.2f} cm, σ = {std:.2f} cm")
    ax.axvline(true_cm, color="0.3", ls="--", lw=1, label=f"true distance {true_cm:g} cm")
    ax.set_xlabel("measured distance (cm)")
    ax.set_ylabel("probability density (1/cm)")
    ax.set_title(title or f"Fig. 3(b) Distribution of readings at {true_cm:g} cm")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    lost = r.size - v.size
    if lost:
        ax.text(0.98, 0.97, f"{lost} no-return scans left out", transform=ax.transAxes,
                ha="right", va="top", fontsize=8)
    return save_figure(fig, path)


def plot_sigma(path, table, coeffs, *, paper=SIGMA_PAPER,
               title="Fig. 3(c) Standard deviation") -> Path:
    """Fig. 3(c): std against mean measured distance, fitted eq. 1 and the paper's.

    Parameters
    ----------
    path : str or Path
    table : CalibrationTable
    coeffs : (a, b, c)
        The fitted coefficients.
    paper : (a, b, c)
        Shown for comparison (eq. 1 of the paper by default).
    """
    fig = agg_figure()
    ax = fig.add_subplot()
    m = table.means_cm
    ax.plot(m, table.stds_cm, "o", ms=4, color="C0", label="station std")
    x = np.linspace(0, max(float(m.max()), 300.0) * 1.02, 300)
    ax.plot(x, sigma_cm(x, coeffs), color="C3", lw=2, label="fitted: " + _poly_label(coeffs))
    if paper is not None:
        ax.plot(x, sigma_cm(x, paper), color="0.3", lw=1.2, ls="--",
                label="paper eq. 1: " + _poly_label(paper))
    ax.set_xlabel("mean measured distance d (cm)")
    ax.set_ylabel("standard deviation σ (cm)")
    ax.set_title(title)
    ax.set_xlim(0, x[-1])
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    resid = table.stds_cm - sigma_cm(m, coeffs)
    rows = [f"{'':>7}{'a':>10}{'b':>10}{'c':>9}",
            f"{'fitted':>7}{coeffs[0]:>10.6f}{coeffs[1]:>10.4f}{coeffs[2]:>9.4f}"]
    if paper is not None:
        rows.append(f"{'paper':>7}{paper[0]:>10.6f}{paper[1]:>10.4f}{paper[2]:>9.4f}")
    rows.append(f"fit residual RMS {np.sqrt(np.mean(resid**2)):.3f} cm")
    ax.text(0.98, 0.03, "\n".join(rows), transform=ax.transAxes, ha="right", va="bottom",
            family="monospace", fontsize=8, bbox=dict(boxstyle="round", fc="white", ec="0.8"))
    return save_figure(fig, path)


def _errors(true_cm, values_cm):
    e = np.asarray(values_cm, dtype=float) - np.asarray(true_cm, dtype=float)
    return float(np.sqrt(np.mean(e**2))), float(np.max(np.abs(e)))


def plot_correction(path, table, corrector, *, holdout=None,
                    title="Fig. 6 Result of correction using the NN") -> Path:
    """Fig. 6: raw and corrected mean readings against true distance.

    Two panels share the x axis: above, readings against true distance with
    the ideal line; below, the error (reading − true) before and after. The
    RMS and maximum errors before and after are printed, for the training
    stations and, when given, the held-out run.

    Parameters
    ----------
    path : str or Path
    table : CalibrationTable
        The training stations.
    corrector : Corrector
        Metres in, metres out (``correct_cm`` is used).
    holdout : CalibrationTable, optional
        Stations the corrector never saw.
    """
    fig = agg_figure()
    fig.set_size_inches(6.4, 6.4)
    ax, ax_err = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    d = table.distances_cm
    corr = np.asarray(corrector.correct_cm(table.means_cm))
    hi = float(max(d.max(), table.means_cm.max(), corr.max())) * 1.04
    ax.plot([0, hi], [0, hi], color="0.55", lw=1, ls="--", label="ideal")
    ax.plot(d, table.means_cm, "o", ms=4, mfc="none", color="C0", label="raw mean reading")
    ax.plot(d, corr, "o", ms=4, color="C3", label="corrected (training stations)")
    ax_err.axhline(0, color="0.55", lw=1, ls="--")
    ax_err.plot(d, table.means_cm - d, "o-", ms=3, lw=0.8, mfc="none", color="C0", label="raw")
    ax_err.plot(d, corr - d, "o-", ms=3, lw=0.8, color="C3", label="corrected")
    lines = []
    raw_rms, raw_max = _errors(d, table.means_cm)
    cor_rms, cor_max = _errors(d, corr)
    lines.append(f"{'':<9}{'raw RMS':>8}{'max':>7}{'NN RMS':>8}{'max':>7}  (cm)")
    lines.append(f"{'training':<9}{raw_rms:>8.2f}{raw_max:>7.2f}{cor_rms:>8.2f}{cor_max:>7.2f}")
    if holdout is not None and len(holdout):
        hd = holdout.distances_cm
        hcorr = np.asarray(corrector.correct_cm(holdout.means_cm))
        ax.plot(hd, hcorr, "^", ms=5, color="C2", label="corrected (held-out run)")
        ax_err.plot(hd, hcorr - hd, "^", ms=4, color="C2", label="corrected, held-out")
        h_raw = _errors(hd, holdout.means_cm)
        h_cor = _errors(hd, hcorr)
        lines.append(f"{'held-out':<9}{h_raw[0]:>8.2f}{h_raw[1]:>7.2f}{h_cor[0]:>8.2f}{h_cor[1]:>7.2f}")
    ax.set_xlim(0, hi)
    ax.set_ylim(0, hi)
    ax.set_ylabel("distance (cm)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.text(0.98, 0.03, "\n".join(lines), transform=ax.transAxes, ha="right", va="bottom",
            family="monospace", fontsize=7.5, bbox=dict(boxstyle="round", fc="white", ec="0.8"))
    ax_err.set_xlabel("true distance (cm)")
    ax_err.set_ylabel("error (cm)")
    ax_err.grid(True, alpha=0.3)
    ax_err.legend(loc="best", fontsize=7, ncols=3)
    return save_figure(fig, path)


def plot_training(path, history, *, goal_mse=None, title="Corrector training (Levenberg–Marquardt)") -> Path:
    """Training MSE (m²) per iteration on a log scale, with the goal line.

    Parameters
    ----------
    path : str or Path
    history : sequence of float
        MSE in m² per iteration, first entry at the initial weights.
    goal_mse : float, optional
    """
    h = np.asarray(history, dtype=float)
    fig = agg_figure()
    ax = fig.add_subplot()
    if h.size:
        ax.semilogy(np.arange(h.size), np.maximum(h, 1e-12), color="C0", lw=1.5, label="training MSE")
    if goal_mse:
        ax.axhline(goal_mse, color="C3", ls="--", lw=1, label=f"goal {goal_mse:.3g} m²")
    ax.set_xlabel("iteration")
    ax.set_ylabel("mean squared error (m²)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right")
    return save_figure(fig, path)


def plot_corrector_curves(path, table, correctors: dict, *,
                          title="The correction each network applies") -> Path:
    """Correction (corrected − reading) against the reading, per network.

    Parameters
    ----------
    path : str or Path
    table : CalibrationTable
        Its stations are drawn as points: true distance − mean reading.
    correctors : dict of str -> Corrector
        Label -> network (e.g. ``{"trained": ..., "published (eq. 2)": ...}``).
    """
    fig = agg_figure()
    ax = fig.add_subplot()
    lo = float(min(table.means_cm.min(), 5.0))
    hi = float(max(table.means_cm.max(), 300.0))
    x = np.linspace(lo, hi, 600)
    ax.axhline(0, color="0.55", lw=1, ls="--")
    styles = ["-", "--", ":", "-."]
    for k, (label, net) in enumerate(correctors.items()):
        ax.plot(x, np.asarray(net.correct_cm(x)) - x, styles[k % 4], lw=1.8, color=f"C{k + 3}",
                label=label)
    ax.plot(table.means_cm, table.distances_cm - table.means_cm, "o", ms=4, color="C0",
            label="stations: true − mean reading")
    ax.axvspan(table.means_cm.min(), table.means_cm.max(), color="0.95", zorder=0,
               label="range of the stations' readings")
    ax.set_xlim(0, hi * 1.02)
    ax.set_xlabel("raw reading (cm)")
    ax.set_ylabel("correction added to the reading (cm)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    return save_figure(fig, path)


def distribution_station(table, readings_cm, prefer_cm: float = 200.0) -> int:
    """Row of the station to show in Fig. 3(b): the one nearest ``prefer_cm`` (the paper's 200 cm)."""
    return int(np.argmin(np.abs(table.distances_cm - prefer_cm)))


def write_calibration_figures(out_dir, calibration, *, holdout=None,
                              station_cm: float = 200.0) -> list[Path]:
    """Write every calibration figure of ``calibration`` into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Created if missing.
    calibration : Calibration
    holdout : CalibrationTable, optional
        A held-out run, shown in Fig. 6; by default the one the calibration
        records it was checked on, if any.
    station_cm : float
        Station for Fig. 3(b) (the nearest one is used).

    Returns
    -------
    list of Path
        ``fig3a_distance.png``, ``fig3b_distribution.png`` (when the
        calibration holds readings), ``fig3c_sigma.png``, ``fig6_correction.png``,
        ``corrector_curves.png``, ``training_loss.png`` (when it holds the history).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if holdout is None:
        holdout = calibration.holdout_table()
    t = calibration.table
    paths = [plot_distance_measurement(out / "fig3a_distance.png", t)]
    if calibration.readings_cm is not None:
        i = distribution_station(t, calibration.readings_cm, station_cm)
        paths.append(plot_distribution(out / "fig3b_distribution.png",
                                       calibration.readings_cm[i], float(t.distances_cm[i])))
    paths.append(plot_sigma(out / "fig3c_sigma.png", t, calibration.sigma_coeffs))
    paths.append(plot_correction(out / "fig6_correction.png", t, calibration.corrector,
                                 holdout=holdout))
    from irmap_gui.core.corrector import PAPER_CORRECTOR

    paths.append(plot_corrector_curves(out / "corrector_curves.png", t, {
        "trained": calibration.corrector, "published (eq. 2)": PAPER_CORRECTOR}))
    training = calibration.meta.get("training") or {}
    history = training.get("history_mse_m2")
    if history:
        from irmap_gui.core.training import GOAL_MSE_M2

        paths.append(plot_training(out / "training_loss.png", history,
                                   goal_mse=training.get("goal_mse_m2", GOAL_MSE_M2)))
    return paths
