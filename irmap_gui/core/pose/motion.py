"""A constant-velocity Kalman filter for tracking without odometry.

Without odometry the tracker predicts each scan's pose from the motion so
far. Repeating the last corrected motion (an exponential average of it)
hands every match's error on to the next prediction: along a corridor, where
the walls fix only the direction across, a match drawn a few centimetres
back slows the estimate, and the next match, made against a map that has
fallen behind with it, agrees. Here the velocity is part of the state, with
its own covariance: a match corrects the pose, and through the pose the
velocity, only along the directions it constrains (its covariance says
which), so a match fixed only across a corridor leaves the speed along it to
the motion before.

State (per scan): ``(x_cm, y_cm, theta_rad, v_cm, omega_rad)``, a
unicycle's pose, forward speed and turn rate (a wheeled robot does not
move sideways); speed and turn rate are random walks per scan.

With a ``history`` the filter keeps its last predictions and corrections,
and :meth:`VelocityFilter.smoothed_pose` gives the pose of a scan a few
scans back as the matches since then see it (a Rauch-Tung-Striebel pass over
the window): the tracker puts a scan's end points into its hit map from
there, not from the filtered pose of the moment.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numba
import numpy as np

from irmap_gui.core.pose import se2

#: Longest gap (in scan periods) the prediction extrapolates the motion over.
MAX_GAP_SCANS = 3.0

_TAU = 2.0 * math.pi


@dataclass(frozen=True)
class VelocitySettings:
    """Attributes
    ----------
    accel_cm : float
        Standard deviation of the forward speed's change per scan (cm per scan, per scan).
    accel_deg : float
        Standard deviation of the turn rate's change per scan (degrees per scan, per scan).
    pose_cm, pose_deg : float
        Standard deviation of the pose's own random error per scan (sideways slip included).
    start_velocity_cm, start_velocity_deg : float
        Standard deviation of the unknown speed and turn rate at the first scan.

    The defaults were chosen on ``benchmarks/bench_pose.py``'s run without
    odometry (docs/pose.md, *Without odometry*).
    """

    accel_cm: float = 0.05
    accel_deg: float = 0.5
    pose_cm: float = 0.1
    pose_deg: float = 0.2
    start_velocity_cm: float = 5.0
    start_velocity_deg: float = 5.0

    def validate(self) -> "VelocitySettings":
        for k, v in asdict(self).items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"velocity filter {k} must be > 0, got {v!r}")
        return self


class VelocityFilter:
    """The filter (see the module's docstring); ``settings``: :class:`VelocitySettings`.

    ``history``: how many scans back :meth:`smoothed_pose` can reach (0: none kept).
    The arithmetic is compiled (:func:`_predict`, :func:`_update`,
    :func:`_smooth`): a 5-state filter's numpy calls cost more than its sums.
    """

    def __init__(self, settings: VelocitySettings | None = None, history: int = 0):
        if not (isinstance(history, int) and history >= 0):
            raise ValueError(f"velocity filter history must be a whole number >= 0, got {history!r}")
        self.history = history
        st = (settings or VelocitySettings()).validate()
        self.Q = np.diag([st.pose_cm ** 2, st.pose_cm ** 2, math.radians(st.pose_deg) ** 2,
                          st.accel_cm ** 2, math.radians(st.accel_deg) ** 2])
        self.P0v = np.diag([st.start_velocity_cm ** 2, math.radians(st.start_velocity_deg) ** 2])
        # the last ``history + 1`` scans, oldest first: predicted and corrected states,
        # corrected covariances, and the smoother's gain from each scan to the next
        n = history + 1
        self._pred = np.zeros((n, 5))
        self._corr = np.zeros((n, 5))
        self._cov = np.zeros((n, 5, 5))
        self._gain = np.zeros((n, 5, 5))
        self._kept = 0
        self.x = None
        self.P = None

    def start(self, pose) -> None:
        self._kept = 0
        self.x = np.zeros(5)
        self.x[:3] = np.asarray(pose, dtype=float).reshape(3)
        self.P = np.zeros((5, 5))
        self.P[3:, 3:] = self.P0v

    def predict(self, scans: float = 1.0) -> np.ndarray:
        """The pose ``scans`` scan periods on (the state moves on to it): a unicycle, forward speed and turn rate.

        ``scans`` is the time since the last scan over the scan period (1 but
        for a dropped scan or a pause), so the speed stays one per scan period.
        """
        # a pause is not a run at full speed: at most a few periods are extrapolated
        n = min(float(scans), MAX_GAP_SCANS) if math.isfinite(scans) and scans > 0 else 1.0
        x, P, F = _predict(self.x, self.P, self.Q, n)
        self.x, self.P = x, P
        if self.history > 0:
            k = self._kept
            if k == self.history + 1:  # full: the oldest goes
                for a in (self._pred, self._corr, self._cov, self._gain):
                    a[:-1] = a[1:]
                k -= 1
            if k > 0:
                # the last scan's correction is final now: its smoother gain P F' P_pred^-1, once
                _gain(self._cov[k - 1], F, P, self._gain[k - 1])
            self._pred[k] = x
            self._corr[k] = x
            self._cov[k] = P
            self._kept = k + 1
        return x[:3].copy()

    @property
    def pose_covariance(self) -> np.ndarray:
        return self.P[:3, :3].copy()

    def update(self, z, R) -> np.ndarray:
        """Correct by a measured pose ``z`` with covariance ``R`` (3 x 3); returns the pose."""
        z = np.asarray(z, dtype=float).reshape(3)
        R = np.ascontiguousarray(R, dtype=float).reshape(3, 3)
        self.x, self.P = _update(self.x, self.P, z, R)
        if self._kept:
            self._corr[self._kept - 1] = self.x
            self._cov[self._kept - 1] = self.P
        return self.x[:3].copy()

    def smoothed_pose(self, lag: int) -> np.ndarray:
        """The pose ``lag`` scans back (at most ``history``), smoothed by the corrections since.

        A Rauch-Tung-Striebel pass over the kept scans: each correction moves
        the scans before it too, through the motion that links them. ``lag``
        0 is the filtered pose of now.
        """
        lag = min(int(lag), self._kept - 1)
        if lag <= 0:
            return self.x[:3].copy()
        return _smooth(self._pred, self._corr, self._gain, self._kept, lag)


@numba.njit(nogil=True, cache=True)
def _wrap(a):
    return (a + math.pi) % _TAU - math.pi


@numba.njit(nogil=True, cache=True)
def _predict(x0, P0, Q, n):
    """(state, covariance, Jacobian) one prediction on: the unicycle's arc along its chord."""
    v = x0[3] * n
    w = x0[4] * n
    # the move along the arc's chord, at the mid heading
    tm = x0[2] + 0.5 * w
    c, s = math.cos(tm), math.sin(tm)
    F = np.eye(5)
    F[0, 2] = -v * s
    F[0, 3] = n * c
    F[0, 4] = -0.5 * n * v * s
    F[1, 2] = v * c
    F[1, 3] = n * s
    F[1, 4] = 0.5 * n * v * c
    F[2, 4] = n
    x = np.empty(5)
    x[0] = x0[0] + v * c
    x[1] = x0[1] + v * s
    x[2] = _wrap(x0[2] + w)
    x[3] = x0[3]
    x[4] = x0[4]
    # the pose noise sideways and along, in the robot's frame; both grow with the time gone by
    Qn = Q * n
    a, b, d = Qn[0, 0], Qn[0, 1], Qn[1, 1]
    Qn[0, 0] = c * (c * a - s * b) - s * (c * b - s * d)
    Qn[0, 1] = s * (c * a - s * b) + c * (c * b - s * d)
    Qn[1, 0] = Qn[0, 1]
    Qn[1, 1] = s * (s * a + c * b) + c * (s * b + c * d)
    P = _mul(_mul(F, P0), F.T) + Qn
    return x, P, F


@numba.njit(nogil=True, cache=True)
def _mul(A, B):
    """``A @ B`` of two small matrices, each sum in order (numpy's may take another)."""
    C = np.empty((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc += A[i, k] * B[k, j]
            C[i, j] = acc
    return C


@numba.njit(nogil=True, cache=True)
def _update(x0, P0, z, R):
    """(state, covariance) corrected by a measured pose ``z`` with covariance ``R``."""
    y = np.empty(3)
    for i in range(3):
        y[i] = z[i] - x0[i]
    y[2] = _wrap(y[2])
    S = P0[:3, :3] + R
    # 3 x 3 inverse by the adjugate
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, i_ = S[2, 0], S[2, 1], S[2, 2]
    A = np.empty((3, 3))
    A[0, 0], A[0, 1], A[0, 2] = e * i_ - f * h, c * h - b * i_, b * f - c * e
    A[1, 0], A[1, 1], A[1, 2] = f * g - d * i_, a * i_ - c * g, c * d - a * f
    A[2, 0], A[2, 1], A[2, 2] = d * h - e * g, b * g - a * h, a * e - b * d
    det = a * A[0, 0] + b * A[1, 0] + c * A[2, 0]
    K = _mul(P0[:, :3], A) / det
    x = x0 + _mul(K, y.reshape(3, 1))[:, 0]
    x[2] = _wrap(x[2])
    P = P0 - _mul(K, P0[:3, :])
    Ps = np.empty((5, 5))
    for r in range(5):
        for q in range(5):
            Ps[r, q] = 0.5 * (P[r, q] + P[q, r])
    return x, Ps


@numba.njit(nogil=True, cache=True)
def _gain(Pc, F, Ppred, out):
    """``out = Pc F' Ppred^-1``: the smoother's gain from a scan to the next."""
    # Ppred is symmetric: out' = Ppred^-1 (F Pc), solved
    out[:, :] = np.linalg.solve(Ppred, _mul(F, Pc)).T


@numba.njit(nogil=True, cache=True)
def _smooth(pred, corr, gain, kept, lag):
    xs = corr[kept - 1].copy()
    for j in range(kept - 2, kept - 2 - lag, -1):
        d = xs - pred[j + 1]
        d[2] = _wrap(d[2])
        nx = corr[j].copy()
        for r in range(5):
            acc = 0.0
            for k in range(5):
                acc += gain[j, r, k] * d[k]
            nx[r] += acc
        xs = nx
    xs[2] = _wrap(xs[2])
    return xs[:3].copy()
