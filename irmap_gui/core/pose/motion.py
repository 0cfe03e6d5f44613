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

import numpy as np

from irmap_gui.core.pose import se2

#: Longest gap (in scan periods) the prediction extrapolates the motion over.
MAX_GAP_SCANS = 3.0

_H = np.hstack([np.eye(3), np.zeros((3, 2))])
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
    """

    def __init__(self, settings: VelocitySettings | None = None, history: int = 0):
        if not (isinstance(history, int) and history >= 0):
            raise ValueError(f"velocity filter history must be a whole number >= 0, got {history!r}")
        self.history = history
        # per scan: [predicted state, corrected state, smoother gain to the next scan (None until it comes)]
        self._steps: list = []
        st = (settings or VelocitySettings()).validate()
        self.Q = np.diag([st.pose_cm ** 2, st.pose_cm ** 2, math.radians(st.pose_deg) ** 2,
                          st.accel_cm ** 2, math.radians(st.accel_deg) ** 2])
        self.P0v = np.diag([st.start_velocity_cm ** 2, math.radians(st.start_velocity_deg) ** 2])
        self.x = None
        self.P = None

    def start(self, pose) -> None:
        self._steps = []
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
        x, y, t, v, w = self.x
        v, w = v * n, w * n
        # the move along the arc's chord, at the mid heading
        tm = t + 0.5 * w
        c, s = math.cos(tm), math.sin(tm)
        F = np.eye(5)
        F[0, 2] = -v * s
        F[0, 3] = n * c
        F[0, 4] = -0.5 * n * v * s
        F[1, 2] = v * c
        F[1, 3] = n * s
        F[1, 4] = 0.5 * n * v * c
        F[2, 4] = n
        self.x = np.array([x + v * c, y + v * s, float(se2.wrap(t + w)), self.x[3], self.x[4]])
        # the pose noise sideways and along, in the robot's frame; both grow with the time gone by
        Q = self.Q * n
        R = np.array([[c, -s], [s, c]])
        Q[:2, :2] = R @ Q[:2, :2] @ R.T
        self.P = F @ self.P @ F.T + Q
        if self.history > 0:
            if self._steps:
                # the last scan's correction is final now: its smoother gain P F' P_pred^-1, once
                prev = self._steps[-1]
                prev[2] = np.linalg.solve(self.P, F @ prev[3]).T
            self._steps.append([self.x.copy(), self.x.copy(), None, self.P.copy()])
            del self._steps[:-self.history - 1]
        return self.x[:3].copy()

    @property
    def pose_covariance(self) -> np.ndarray:
        return self.P[:3, :3].copy()

    def update(self, z, R) -> np.ndarray:
        """Correct by a measured pose ``z`` with covariance ``R`` (3 x 3); returns the pose."""
        z = np.asarray(z, dtype=float).reshape(3)
        y = z - self.x[:3]
        y[2] = float(se2.wrap(y[2]))
        S = self.P[:3, :3] + np.asarray(R, dtype=float)
        K = self.P[:, :3] @ np.linalg.inv(S)
        self.x = self.x + K @ y
        self.x[2] = float(se2.wrap(self.x[2]))
        self.P = (np.eye(5) - K @ _H) @ self.P
        self.P = 0.5 * (self.P + self.P.T)
        if self._steps:
            self._steps[-1][1] = self.x.copy()
            self._steps[-1][3] = self.P.copy()
        return self.x[:3].copy()

    def smoothed_pose(self, lag: int) -> np.ndarray:
        """The pose ``lag`` scans back (at most ``history``), smoothed by the corrections since.

        A Rauch-Tung-Striebel pass over the kept scans: each correction moves
        the scans before it too, through the motion that links them. ``lag``
        0 is the filtered pose of now.
        """
        h = self._steps
        lag = min(int(lag), len(h) - 1)
        if lag <= 0:
            return self.x[:3].copy()
        xs = h[-1][1].copy()
        for j in range(len(h) - 2, len(h) - 2 - lag, -1):
            d = xs - h[j + 1][0]
            d[2] = (d[2] + math.pi) % _TAU - math.pi
            xs = h[j][1] + h[j][2] @ d
        xs[2] = (xs[2] + math.pi) % _TAU - math.pi
        return xs[:3].copy()
