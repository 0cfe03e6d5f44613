"""Training the 1-6-2-1 range corrector with Levenberg–Marquardt (paper §III.A).

The paper trains its network on (mean reading, true distance) pairs with
Levenberg–Marquardt, "learning rate 0.01", and stops at an error goal of
2.5e-5, which we read as a mean squared error in m² (an RMS of 5 mm; see the
design notes). We follow it:

* Levenberg–Marquardt with an analytic Jacobian: each iteration solves
  ``(JᵀJ + μI) Δ = Jᵀe``; μ starts at the paper's 0.01, is divided by 10
  after a step that lowers the error and multiplied by 10 until one does
  (the rule of MATLAB's ``trainlm``, the usual trainer of such networks);
* a restart stops as soon as its MSE reaches ``goal_mse`` (the paper's goal
  is also what keeps 29 weights from chasing the noise of 30 station
  means), after ``max_iter`` iterations, or when no step lowers the error
  (μ beyond 1e10: "stalled");
* several restarts from seeded Nguyen–Widrow initialisations; the result is
  the same, bit for bit, for a seed.

``solver="scipy"`` runs each restart through
:func:`scipy.optimize.least_squares` with ``method="lm"`` (MINPACK's
``lmder``) instead, or ``method="trf"`` when there are fewer pairs than the
29 weights (MINPACK's LM needs at least as many residuals as parameters).
It reaches the same quality but is not the default: with scipy 1.17 the
MINPACK path gave different networks for the same seed from one call to the
next (its steps depend on what the heap held before the call; the inputs it
was given were identical bit for bit), and training must be repeatable.

Which restart wins. A restart is *usable* when its network is strictly
increasing over the training readings (a corrector that folds back cannot be
right and cannot be inverted). Among usable restarts that reached the goal
(preferring those that increase over the whole 0.05–3.2 m working range),
the one with the smallest *roughness* wins: the largest gap, at the midpoint
between neighbouring stations, between the network and the straight line
joining the two stations' targets. On 10 cm stations the true curve is within
a millimetre of that line, so a large gap means the network wiggles between
the points it was fitted to. This uses only the training data.

"Did not converge" means: no usable restart reached ``goal_mse`` (within
``max_iter`` iterations, before stalling). The best usable restart (lowest
MSE) is still returned, with ``converged=False`` and a message saying what
to try.

Inputs are scaled to [-1, 1] internally; the scaling is folded back into the
weights, so the returned :class:`~irmap_gui.core.corrector.Corrector` takes
metres and gives metres.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from irmap_gui.core.corrector import N_PARAMS, Corrector
from irmap_gui.errors import UserError

#: The paper's training goal, read as a mean squared error in m².
GOAL_MSE_M2 = 2.5e-5
#: Initial Levenberg–Marquardt damping: the paper's "learning rate" 0.01.
MU_INITIAL = 0.01
#: Damping is divided by this after a step that lowers the error, multiplied after one that does not.
MU_FACTOR = 10.0
#: Damping beyond which no step lowers the error: the restart has stalled.
MU_MAX = 1e10
#: Readings (m) over which a corrector should increase (and can be inverted).
WORKING_RANGE_M = (0.05, 3.2)


class TrainingCancelled(UserError):
    """Training was cancelled; nothing was produced (the previous corrector stays)."""


@dataclass(frozen=True, eq=False)
class TrainingResult:
    """The outcome of :func:`train_corrector`.

    Attributes
    ----------
    corrector : Corrector
        The chosen network, metres in and metres out.
    history : list of float
        Training MSE (m²) at each iteration of the chosen restart, first
        entry at the initial weights.
    converged : bool
        True when the chosen restart reached ``goal_mse`` and is strictly
        increasing over the training readings.
    mse : float
        Final MSE of the chosen network on the training pairs, m².
    rms_m : float
        ``sqrt(mse)``, m.
    message : str
        One or two sentences on what happened (fallbacks, why it did not
        converge, what to try).
    seconds : float
        Wall-clock time of the whole training.
    restarts_run : int
        Restarts actually run.
    best_restart : int
        Index of the chosen restart.
    restart_mse : list of float
        Final MSE of every restart run.
    restart_histories : list of list of float
        Per-iteration MSE of every restart run.
    method : str
        ``"lm"`` (this module's Levenberg–Marquardt), ``"scipy-lm"`` (MINPACK)
        or ``"scipy-trf"`` (scipy's fallback for fewer pairs than weights).
    goal_mse : float
        The goal the restarts were stopped at, m².
    stop_reasons : list of str
        Why each restart stopped: ``"goal"``, ``"iteration cap"``,
        ``"stalled"`` (no step lowers the error any more) or, for
        ``solver="scipy"``, ``"optimiser tolerance"``.
    restart_increasing : list of bool
        Whether each restart's network is strictly increasing over the
        training readings.
    restart_roughness_m : list of float
        Each restart's roughness (see module notes), m.
    restart_increasing_whole : list of bool
        Whether each restart's network increases over the whole working
        range :data:`WORKING_RANGE_M` as well.
    roughness_m : float
        Largest midpoint gap of the chosen network (see module notes), m;
        NaN with fewer than two pairs.
    """

    corrector: Corrector
    history: list
    converged: bool
    mse: float
    rms_m: float
    message: str
    seconds: float
    restarts_run: int
    best_restart: int = 0
    restart_mse: list = field(default_factory=list)
    restart_histories: list = field(default_factory=list)
    method: str = "lm"
    roughness_m: float = float("nan")
    goal_mse: float = GOAL_MSE_M2
    stop_reasons: list = field(default_factory=list)
    restart_increasing: list = field(default_factory=list)
    restart_roughness_m: list = field(default_factory=list)
    restart_increasing_whole: list = field(default_factory=list)

    def summary(self) -> dict:
        """JSON-able summary (for calibration files and ``--json``)."""
        return {
            "converged": bool(self.converged),
            "mse_m2": float(self.mse),
            "rms_m": float(self.rms_m),
            "iterations": max(len(self.history) - 1, 0),
            "restarts_run": int(self.restarts_run),
            "best_restart": int(self.best_restart),
            "method": self.method,
            "goal_mse_m2": float(self.goal_mse),
            "seconds": float(self.seconds),
            "roughness_m": None if not np.isfinite(self.roughness_m) else float(self.roughness_m),
            "message": self.message,
            "history_mse_m2": [float(v) for v in self.history],
        }


class _Stop(Exception):
    """Raised from inside the optimiser to end a restart early."""


def _unpack(p):
    return p[0:6], p[6:12], p[12:24].reshape(2, 6), p[24:26], p[26:28], p[28]


# The products below are written as broadcasts and short sums rather than
# BLAS matrix products, whose rounding may depend on memory alignment and
# thread count: Levenberg–Marquardt amplifies a last-bit difference into a
# different network, and training must be the same, bit for bit, for a seed.
# (The one LAPACK call, the 29 x 29 solve, is repeatable: the test suite
# compares a training in a fresh interpreter with one in the test process.)


def _forward(p, xn):
    W1, b1, W2, b2, W3, b3 = _unpack(p)
    h1 = np.tanh(xn[:, None] * W1 + b1)  # (n, 6)
    h2 = np.tanh((h1[:, None, :] * W2).sum(axis=2) + b2)  # (n, 2)
    return h1, h2, h2[:, 0] * W3[0] + h2[:, 1] * W3[1] + b3


def _jacobian(p, xn):
    """(n, 29) derivative of the network output w.r.t. the parameter vector."""
    _, _, W2, _, W3, _ = _unpack(p)
    h1, h2, _ = _forward(p, xn)
    n = xn.shape[0]
    J = np.empty((n, N_PARAMS))
    d2 = (1.0 - h2 * h2) * W3  # (n, 2) dy/d(pre-activation 2)
    d1 = (d2[:, 0:1] * W2[0] + d2[:, 1:2] * W2[1]) * (1.0 - h1 * h1)  # (n, 6) dy/d(pre-act. 1)
    J[:, 0:6] = d1 * xn[:, None]
    J[:, 6:12] = d1
    J[:, 12:24] = (d2[:, :, None] * h1[:, None, :]).reshape(n, 12)
    J[:, 24:26] = d2
    J[:, 26:28] = h2
    J[:, 28] = 1.0
    return J


def _nguyen_widrow(rng: np.random.Generator) -> np.ndarray:
    """Initial weights for inputs and targets scaled to [-1, 1].

    The six first-layer units get slopes of about 0.7·6 and centres spread
    over the input interval (Nguyen & Widrow, 1990), so each starts on a
    different part of the curve; the rest start small.
    """
    beta = 0.7 * 6.0
    W1 = rng.uniform(0.5, 1.0, 6) * beta * rng.choice([-1.0, 1.0], 6)
    centres = rng.permutation(np.linspace(-1.0, 1.0, 6) + rng.uniform(-0.2, 0.2, 6))
    b1 = -W1 * centres
    rest = rng.uniform(-0.5, 0.5, 12 + 2 + 2)
    return np.concatenate([W1, b1, rest, [0.0]])


def _fold_scaling(p, x_mid, x_half, y_mid, y_half) -> Corrector:
    """Corrector in metres from parameters trained on scaled data."""
    W1, b1, W2, b2, W3, b3 = _unpack(np.asarray(p, dtype=float))
    return Corrector(
        W1=W1 / x_half,
        b1=b1 - W1 * x_mid / x_half,
        W2=W2,
        b2=b2,
        W3=W3 * y_half,
        b3=b3 * y_half + y_mid,
    )


def roughness_m(corrector, reading_m, true_m) -> float:
    """Largest gap between the network and the chords of neighbouring pairs, m.

    Parameters
    ----------
    corrector : callable
        Metres in, metres out.
    reading_m, true_m : (N,) array_like
        Training pairs; sorted by reading here.
    """
    x = np.asarray(reading_m, dtype=float)
    y = np.asarray(true_m, dtype=float)
    if x.size < 2:
        return float("nan")
    order = np.argsort(x)
    x, y = x[order], y[order]
    mid_x = 0.5 * (x[1:] + x[:-1])
    mid_y = 0.5 * (y[1:] + y[:-1])
    return float(np.max(np.abs(np.asarray(corrector(mid_x)) - mid_y)))


def _is_increasing(corrector, lo: float, hi: float, n: int = 400) -> bool:
    g = np.linspace(lo, hi, n)
    return bool(np.all(np.diff(np.asarray(corrector(g))) > 0))


def _levenberg_marquardt(p, xn, yn, on_iteration, *, mu=MU_INITIAL):
    """One restart of Levenberg–Marquardt on the scaled pairs.

    Each iteration solves ``(JᵀJ + μI) Δ = Jᵀe`` and takes ``p − Δ`` if it
    lowers the squared error, dividing μ by 10; otherwise μ is multiplied
    by 10 and the step retried (Marquardt 1963; the rule of MATLAB's
    ``trainlm``, the trainer of networks like the paper's).

    Parameters
    ----------
    p : (29,) ndarray
        Initial parameters (scaled units).
    xn, yn : (N,) ndarray
        Scaled inputs and targets.
    on_iteration : callable(mse) -> str or None
        Called at the start and after every accepted step with the current
        MSE (scaled units); a returned reason stops the restart.

    Returns
    -------
    p : (29,) ndarray
    reason : str
    """
    e = _forward(p, xn)[2] - yn
    mse = float(np.mean(e * e))
    eye = np.eye(N_PARAMS)
    reason = on_iteration(mse)
    while reason is None:
        J = _jacobian(p, xn)
        jj = (J[:, :, None] * J[:, None, :]).sum(axis=0)  # (29, 29) JᵀJ
        je = (J * e[:, None]).sum(axis=0)  # (29,) Jᵀe
        if float(np.max(np.abs(je))) <= 1e-15:
            return p, "stalled"
        while mu <= MU_MAX:
            try:
                step = np.linalg.solve(jj + mu * eye, je)
            except np.linalg.LinAlgError:
                step = None
            if step is not None:
                trial = p - step
                e_trial = _forward(trial, xn)[2] - yn
                mse_trial = float(np.mean(e_trial * e_trial))
                if mse_trial < mse:
                    p, e, mse = trial, e_trial, mse_trial
                    mu = max(mu / MU_FACTOR, 1e-20)
                    break
            mu *= MU_FACTOR
        else:
            return p, "stalled"
        reason = on_iteration(mse)
    return p, reason


def _scipy_least_squares(p0, xn, yn, on_iteration, method, max_iter):
    """One restart through :func:`scipy.optimize.least_squares` (``lm`` or ``trf``).

    The Jacobian is evaluated once per iteration, at the accepted point, so
    that is where iterations are counted and stopped (MINPACK has no
    callback).
    """
    from scipy.optimize import least_squares  # only this solver needs scipy (slow to import)

    state = {"p": p0.copy(), "reason": "optimiser tolerance"}
    # scipy's MINPACK wrapper (seen with scipy 1.17) is sensitive to what the
    # heap holds: keeping every array handed to it alive until it returns
    # makes repeats within a process agree far more often, though not always.
    handed_out: list = []

    def residuals(p):
        r = _forward(p, xn)[2] - yn
        handed_out.append(r)
        return r

    def jac(p):
        r = _forward(p, xn)[2] - yn
        state["p"] = p.copy()
        reason = on_iteration(float(np.mean(r * r)))
        if reason is not None:
            state["reason"] = reason
            raise _Stop
        J = _jacobian(p, xn)
        handed_out.append(J)
        return J

    try:
        out = least_squares(residuals, p0, jac=jac, method=method,
                            xtol=1e-12, ftol=1e-12, gtol=1e-12,
                            max_nfev=(max_iter + 1) * 30)
        p = out.x
    except _Stop:
        p = state["p"]
    finally:
        handed_out.clear()
    return p, state["reason"]


def _reasons(runs) -> str:
    counts: dict[str, int] = {}
    for r in runs:
        counts[r[3]] = counts.get(r[3], 0) + 1
    return ", ".join(f"{n} {k}" for k, n in counts.items())


def _check_inputs(reading_m, true_m):
    x = np.asarray(reading_m, dtype=float)
    y = np.asarray(true_m, dtype=float)
    if x.ndim != 1 or y.ndim != 1 or x.shape != y.shape:
        raise ValueError(
            f"training pairs must be two 1-D arrays of the same length, "
            f"got readings {x.shape} and true distances {y.shape}"
        )
    if x.size < 3:
        raise UserError(f"training needs at least 3 (reading, true distance) pairs, got {x.size}")
    bad = ~(np.isfinite(x) & np.isfinite(y))
    if bad.any():
        raise UserError(f"training pair {int(np.argmax(bad))} is not finite")
    if np.any(x <= 0) or np.any(y <= 0):
        raise UserError("training readings and true distances must be positive (metres)")
    if np.ptp(x) == 0 or np.ptp(y) == 0:
        raise UserError("training pairs span no range: every reading (or distance) is the same")
    if np.median(y) > 20.0:
        raise UserError(
            f"true distances look like centimetres (median {np.median(y):.1f}); "
            "the corrector is trained in metres"
        )
    return x, y


def train_corrector(
    reading_m,
    true_m,
    *,
    seed: int = 0,
    restarts: int = 8,
    max_iter: int = 2000,
    goal_mse: float = GOAL_MSE_M2,
    progress=None,
    cancel=None,
    solver: str = "lm",
    mu: float = MU_INITIAL,
) -> TrainingResult:
    """Fit the 1-6-2-1 corrector to (mean reading, true distance) pairs.

    Parameters
    ----------
    reading_m : (N,) array_like
        Mean raw reading at each station, m.
    true_m : (N,) array_like
        True distance of each station, m.
    seed : int
        Seeds the initial weights of every restart; same seed, same result.
    restarts : int
        Number of restarts (>= 1). All are run (unless cancelled) and the
        best is kept, as the module notes describe.
    max_iter : int
        Iteration cap per restart.
    goal_mse : float
        Stop a restart once its MSE (m²) is at or below this; the paper's
        goal by default. 0 trains each restart to the optimiser's tolerance.
    progress : callable ``progress(iteration, mse)``, optional
        Called after every iteration with a count that runs on across
        restarts (1, 2, ...) and the current MSE in m². Called from the
        training thread.
    cancel : callable or threading.Event, optional
        Checked between iterations; when true (``cancel()`` or
        ``cancel.is_set()``) training stops and :class:`TrainingCancelled`
        is raised.
    solver : {"lm", "scipy"}
        ``"lm"``: the Levenberg–Marquardt iteration of this module (the
        default: repeatable bit for bit). ``"scipy"``:
        :func:`scipy.optimize.least_squares` with ``method="lm"`` (MINPACK),
        or ``method="trf"`` with fewer pairs than weights; not repeatable
        bit for bit with scipy 1.17 (see the module notes).
    mu : float
        Initial damping of ``"lm"`` (the paper's "learning rate" 0.01).

    Returns
    -------
    TrainingResult

    Raises
    ------
    UserError
        For unusable inputs (fewer than 3 pairs, non-finite, no spread).
    TrainingCancelled
        When ``cancel`` fired.
    """
    t0 = time.perf_counter()
    x, y = _check_inputs(reading_m, true_m)
    restarts = int(restarts)
    max_iter = int(max_iter)
    if restarts < 1:
        raise UserError(f"restarts must be at least 1, got {restarts}")
    if max_iter < 1:
        raise UserError(f"max_iter must be at least 1, got {max_iter}")
    if not (np.isfinite(goal_mse) and goal_mse >= 0):
        raise UserError(f"goal_mse must be a finite number >= 0, got {goal_mse}")
    if solver not in ("lm", "scipy"):
        raise UserError(f"solver must be 'lm' or 'scipy', got {solver!r}")
    if not (np.isfinite(mu) and mu > 0):
        raise UserError(f"mu must be a positive number, got {mu}")

    if cancel is None:
        is_cancelled = lambda: False  # noqa: E731
    elif hasattr(cancel, "is_set"):
        is_cancelled = cancel.is_set
    else:
        is_cancelled = cancel

    x_mid, x_half = 0.5 * (x.max() + x.min()), 0.5 * np.ptp(x)
    y_mid, y_half = 0.5 * (y.max() + y.min()), 0.5 * np.ptp(y)
    xn = (x - x_mid) / x_half
    yn = (y - y_mid) / y_half
    goal_n = goal_mse / y_half**2  # the goal in scaled units
    if solver == "lm":
        method = "lm"
    else:
        method = "scipy-lm" if x.size >= N_PARAMS else "scipy-trf"

    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(restarts)]
    total_iter = 0
    runs = []  # (params, mse_m2, history, stop reason)
    for rng in rngs:
        if is_cancelled():
            raise TrainingCancelled("training cancelled; the previous corrector stays in force")
        p0 = _nguyen_widrow(rng)
        history: list[float] = []

        def on_iteration(mse_n):
            """Record one iteration; a reason string asks the solver to stop (cancel raises)."""
            nonlocal total_iter
            history.append(mse_n * y_half**2)
            if len(history) > 1:
                total_iter += 1
                if progress is not None:
                    progress(total_iter, history[-1])
            if is_cancelled():
                raise TrainingCancelled(
                    "training cancelled; the previous corrector stays in force"
                )
            if mse_n <= goal_n:
                return "goal"
            if len(history) > max_iter:
                return "iteration cap"
            return None

        if solver == "lm":
            p, reason = _levenberg_marquardt(p0, xn, yn, on_iteration, mu=mu)
        else:
            p, reason = _scipy_least_squares(p0, xn, yn, on_iteration, method[6:], max_iter)
        mse = float(np.mean((_forward(p, xn)[2] - yn) ** 2)) * y_half**2
        if not history or history[-1] != mse:
            history.append(mse)
        runs.append((p, mse, history, reason))

    candidates = []
    for i, (p, mse, _history, _reason) in enumerate(runs):
        net = _fold_scaling(p, x_mid, x_half, y_mid, y_half)

        def scaled_net(xm, p=p):  # the same network, evaluated without BLAS
            return _forward(p, (np.asarray(xm, dtype=float) - x_mid) / x_half)[2] * y_half + y_mid

        increasing = _is_increasing(scaled_net, x.min(), x.max())
        reached = mse <= goal_mse * (1 + 1e-9)
        whole = _is_increasing(scaled_net, min(WORKING_RANGE_M[0], x.min()),
                               max(WORKING_RANGE_M[1], x.max()), n=800)
        candidates.append((i, net, mse, increasing, reached, roughness_m(scaled_net, x, y), whole))

    good = [c for c in candidates if c[3] and c[4]]
    # a network that also increases over the whole working range (where the
    # corrector can be inverted) is preferred to one that folds outside the stations
    good = [c for c in good if c[6]] or good
    usable = [c for c in candidates if c[3]]
    notes = []
    if method == "scipy-trf":
        notes.append(
            f"{x.size} pairs are fewer than the network's {N_PARAMS} weights, so "
            "MINPACK's Levenberg–Marquardt cannot run; trained with scipy's trust-region "
            "method (trf) instead. More stations give a better-determined fit"
        )
    elif x.size < N_PARAMS:
        notes.append(
            f"{x.size} pairs are fewer than the network's {N_PARAMS} weights: the fit is "
            "under-determined (held in check only by the damping and the goal stop), so "
            "check it at distances it was not trained on, or record more stations"
        )
    if good:
        best = min(good, key=lambda c: c[5])
        converged = True
        notes.insert(0, (
            f"converged: restart {best[0] + 1} of {len(runs)} reached MSE {best[2]:.3g} m² "
            f"(RMS {np.sqrt(best[2]) * 1000:.2f} mm, goal {goal_mse:.3g} m²) "
            f"in {len(runs[best[0]][2]) - 1} iterations; "
            f"{sum(c[3] and c[4] for c in candidates)} of {len(runs)} restarts reached the goal, "
            "the smoothest was kept"
        ))
        if not best[6]:
            notes.append(
                "the kept network does not increase over the whole "
                f"{WORKING_RANGE_M[0]:g}-{WORKING_RANGE_M[1]:g} m range (only over the stations'): "
                "readings outside the stations will be corrected poorly"
            )
    elif usable:
        best = min(usable, key=lambda c: c[2])
        converged = False
        notes.insert(0, (
            f"did not converge: no restart reached the goal MSE {goal_mse:.3g} m² within "
            f"{max_iter} iterations ({_reasons(runs)}); the best reached {best[2]:.3g} m² "
            f"(RMS {np.sqrt(best[2]) * 1000:.2f} mm). Try more restarts or another seed, "
            "and check the calibration table for a bad station"
        ))
    else:
        best = min(candidates, key=lambda c: c[2])
        converged = False
        notes.insert(0, (
            "did not converge: no restart gave a corrector that increases with the "
            f"reading (best MSE {best[2]:.3g} m²). Try more restarts or another seed, "
            "and check that the mean readings increase with distance"
        ))
    i = best[0]
    return TrainingResult(
        corrector=best[1],
        history=list(runs[i][2]),
        converged=converged,
        mse=best[2],
        rms_m=float(np.sqrt(best[2])),
        message="; ".join(notes) if len(notes) > 1 else notes[0],
        seconds=time.perf_counter() - t0,
        restarts_run=len(runs),
        best_restart=i,
        restart_mse=[r[1] for r in runs],
        restart_histories=[list(r[2]) for r in runs],
        stop_reasons=[r[3] for r in runs],
        restart_increasing=[c[3] for c in candidates],
        restart_roughness_m=[c[5] for c in candidates],
        restart_increasing_whole=[c[6] for c in candidates],
        method=method,
        roughness_m=best[5],
        goal_mse=float(goal_mse),
    )
