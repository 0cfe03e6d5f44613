"""Adaptive fusion of odometry and matches: a Kalman filter that learns its noise.

The tracker's fixed fusion (``TrackerSettings.fuse``) weighs each match
against an odometry error model wide enough for a drift nobody has measured
yet, and so takes most of every match's own error (a match of 30 to 60
returns fixes the heading to about a degree). This filter instead:

1. carries the odometry's systematic errors in its state: a distance scale
   error ``sigma`` (the true translation is the odometry's times
   ``1 + sigma``), a turn scale error ``tau`` (the true heading change is
   the odometry's times ``1 + tau``: a wheel scale error stretches turns as
   much as distances) and a heading drift ``beta`` (rad per cm driven, added
   to every increment's heading change). The prediction is the calibrated
   odometry; a steady drift is learnt by the filter itself, with the gain
   the covariances give, instead of only by a separate fit;
2. learns the match noise ``R`` from the residuals (covariance matching:
   ``E[εεᵀ] + P⁺`` with ε the match minus the updated pose, Mohamed and
   Schwarz's adaptive Kalman filter), as a per-component factor on the
   matcher's own covariance, with exponential forgetting and a floor;
3. learns the heading's random process noise per cm driven from the
   matches' structure function: the heading difference between match and
   odometry over a long lag (``lag`` matches), with the drift learnt so far
   taken out, has a variance ``2 r + q Δs``; beyond the matcher's
   correlation length (its errors follow the room's geometry for tens of
   scans) the match noise is a constant and the growth with travel is the
   odometry's. A short-lag estimate cannot tell the two apart (lag-0
   statistics fix only ``P + R``; lag-1 whiteness takes the matcher's
   correlated errors for odometry noise), so the long lag is the estimate.

With exact odometry and independent match errors the learnt process noise
stays at its floor and the error states near zero, the gain falls to a few
per cent and the pose follows the odometry, the matches' noise averaged
over many scans; with drifting odometry the error states take the
systematic part (tests/core/pose/test_fusion.py). Matched against a map
made of its own poses it does worse than the tracker's fixed fusion: a low
gain lets the map follow the odometry, and the next match agrees with it
(docs/pose.md, *Adaptive fusion*), so the pose stage does not use it.

State: ``(x_cm, y_cm, theta_rad, sigma, tau, beta_rad_per_cm)``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from irmap_gui.core.pose import se2


@dataclass(frozen=True)
class AdaptiveSettings:
    """Attributes
    ----------
    translation_var_per_cm : float
        Random translation error of the odometry, along and across, cm² per cm driven.
    heading_var_floor : float
        Floor of the learnt random heading error, rad² per cm driven.
    heading_var_init : float
        Its value before the structure function has a long lag's worth of matches.
    turn_std : float
        Random heading error per radian turned (fraction).
    scale_std, turn_scale_std, drift_std_deg_per_m : float
        Prior standard deviations of the scale error, the turn scale error and the heading drift.
    scale_walk_per_cm, turn_walk_per_rad, drift_walk_per_cm : float
        Their random walks: variance added per cm driven (fraction², (rad/cm)²);
        the turn scale's per radian turned; the defaults let them change by
        1 % and 0.5 °/m over 10 m, and 1 % over 10 turns.
    r_floor, r_init : float
        Floor and initial value of the learnt factor on the matcher's
        covariance (the variance of a match's error, from the residuals).
    r_inflate_xy, r_inflate_heading : float
        The learnt match variance is multiplied by these in the gain: a
        match's errors are not independent from one match to the next
        (they follow the room's geometry, and the map matched against is
        made of the poses the filter gave the scans before), so a match
        is worth far less than one independent measurement. Chosen on
        ``benchmarks/bench_pose.py`` (docs/pose.md).
    forgetting : float
        Per-match weight of the past in the learnt statistics (0.99: about 100 matches).
    lag : int
        Long lag of the structure function, in matches.
    """

    translation_var_per_cm: float = 0.001
    heading_var_floor: float = 1e-8
    heading_var_init: float = 1e-8
    turn_std: float = 0.02
    scale_std: float = 0.1
    turn_scale_std: float = 0.1
    drift_std_deg_per_m: float = 5.0
    scale_walk_per_cm: float = 1e-7
    turn_walk_per_rad: float = 1e-4 / (10 * 2 * math.pi)
    drift_walk_per_cm: float = (math.radians(0.5) / 100.0) ** 2 / 1000.0
    r_floor: float = 1.0
    r_init: float = 1.0
    r_inflate_xy: float = 16.0
    r_inflate_heading: float = 4.0
    forgetting: float = 0.99
    lag: int = 40

    def validate(self) -> "AdaptiveSettings":
        for name in ("translation_var_per_cm", "heading_var_floor", "heading_var_init", "turn_std", "scale_std",
                     "turn_scale_std", "drift_std_deg_per_m", "scale_walk_per_cm", "turn_walk_per_rad",
                     "drift_walk_per_cm", "r_floor", "r_init", "r_inflate_xy", "r_inflate_heading"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"adaptive fusion {name} must be > 0, got {v!r}")
        if not (0.0 < self.forgetting < 1.0):
            raise ValueError(f"adaptive fusion forgetting must be in (0, 1), got {self.forgetting!r}")
        if int(self.lag) != self.lag or self.lag < 2:
            raise ValueError(f"adaptive fusion lag must be an integer >= 2, got {self.lag!r}")
        return self


class AdaptiveFusion:
    """The filter; :meth:`start`, then per scan :meth:`predict` and, for a match, :meth:`update`."""

    def __init__(self, settings: AdaptiveSettings | None = None):
        self.settings = (settings or AdaptiveSettings()).validate()
        self.x = np.zeros(6)
        self.P = np.zeros((6, 6))
        s = self.settings
        self.r_scale = np.full(3, s.r_init)
        self.q_heading = s.heading_var_init
        self._res_sum = np.zeros(3)  # forgetting sums of (ε² + P⁺) and of the matcher's variances
        self._rm_sum = np.zeros(3)
        self._w = 0.0
        self._sf_sum = 0.0  # structure function: Σ (Δh - βΔs)² and Σ Δs over the long lag
        self._sf_ds = 0.0
        self._sf_n = 0.0
        self._travel = 0.0  # odometry's distance so far
        self._odo_heading = 0.0  # raw odometry's heading change so far (unwrapped)
        self._history: deque = deque(maxlen=int(s.lag) + 1)  # (travel, odometry heading, match heading - odometry heading)
        self._last_h = None

    @property
    def pose(self) -> np.ndarray:
        return self.x[:3].copy()

    @property
    def scale(self) -> float:
        """The learnt factor on the odometry's distances (``1 + sigma``)."""
        return 1.0 + float(self.x[3])

    @property
    def drift_deg_per_m(self) -> float:
        """The learnt heading correction per metre driven (the odometry's drift, negated)."""
        return math.degrees(float(self.x[5])) * 100.0

    @property
    def turn_scale(self) -> float:
        """The learnt factor on the odometry's heading changes (``1 + tau``)."""
        return 1.0 + float(self.x[4])

    def start(self, pose) -> None:
        s = self.settings
        self.x = np.array([*np.asarray(pose, dtype=float)[:3], 0.0, 0.0, 0.0])
        self.P = np.diag([1e-4, 1e-4, 1e-8, s.scale_std ** 2, s.turn_scale_std ** 2,
                          (math.radians(s.drift_std_deg_per_m) / 100.0) ** 2])
        self._history.clear()
        self._travel = 0.0
        self._odo_heading = 0.0
        self._last_h = None

    def set_pose(self, pose, covariance=None) -> None:
        """Take a pose from elsewhere (a scan without odometry); the learnt errors are kept."""
        self.x[:3] = np.asarray(pose, dtype=float)[:3]
        if covariance is not None:
            self.P[:3, :3] = np.asarray(covariance, dtype=float)
            self.P[:3, 3:] = 0.0
            self.P[3:, :3] = 0.0
        self._history.clear()
        self._last_h = None

    def predict(self, inc) -> np.ndarray:
        """Apply one raw odometry increment (robot frame); returns the predicted pose."""
        s = self.settings
        dx, dy, dth = (float(v) for v in inc)
        x, y, th, sig, tau, beta = self.x
        ds = math.hypot(dx, dy)
        c, sn = math.cos(th), math.sin(th)
        ux, uy = (1.0 + sig) * dx, (1.0 + sig) * dy
        self.x = np.array([x + c * ux - sn * uy, y + sn * ux + c * uy,
                           float(se2.wrap(th + (1.0 + tau) * dth + beta * ds)), sig, tau, beta])
        F = np.eye(6)
        F[0, 2], F[1, 2] = -sn * ux - c * uy, c * ux - sn * uy
        F[0, 3], F[1, 3] = c * dx - sn * dy, sn * dx + c * dy
        F[2, 4] = dth
        F[2, 5] = ds
        Q = np.zeros((6, 6))
        q_xy = s.translation_var_per_cm * ds + 1e-4
        Q[0, 0] = Q[1, 1] = q_xy  # isotropic: no rotation needed
        Q[2, 2] = self.q_heading * ds + (s.turn_std * dth) ** 2 + 1e-8
        Q[3, 3] = s.scale_walk_per_cm * ds
        Q[4, 4] = s.turn_walk_per_rad * abs(dth)
        Q[5, 5] = s.drift_walk_per_cm * ds
        self.P = F @ self.P @ F.T + Q
        self._travel += ds
        self._odo_heading += dth
        return self.x[:3].copy()

    def update(self, matched_pose, covariance, flat_free: bool = False, heading_free: bool = False) -> np.ndarray:
        """Correct by a match (its pose and the matcher's covariance); returns the updated pose.

        ``flat_free`` frees the covariance's largest translation axis (an
        ill-constrained match), ``heading_free`` its heading.
        """
        s = self.settings
        z = np.asarray(matched_pose, dtype=float)[:3]
        Rm = np.array(covariance, dtype=float)
        rm_diag = np.maximum(np.diag(Rm).copy(), 1e-12)
        # the learnt factors scale the matcher's covariance, its correlations kept
        f = np.sqrt(self.r_scale * np.array([s.r_inflate_xy, s.r_inflate_xy, s.r_inflate_heading]))
        R = Rm * np.outer(f, f)
        if flat_free:
            ev, vec = np.linalg.eigh(R[:2, :2])
            ev[1] = max(ev[1], 1e6)
            R[:2, :2] = vec @ np.diag(ev) @ vec.T
        if heading_free:
            R[2, 2] = max(R[2, 2], 1e6)
        nu = z - self.x[:3]
        nu[2] = float(se2.wrap(nu[2]))
        P = self.P
        S = P[:3, :3] + R
        K = P[:, :3] @ np.linalg.inv(S)
        self.x = self.x + K @ nu
        self.x[2] = float(se2.wrap(self.x[2]))
        IKH = np.eye(6)
        IKH[:, :3] -= K
        # Joseph form: the gain is not the optimal one while the noise is being learnt
        self.P = IKH @ P @ IKH.T + K @ R @ K.T
        eps = z - self.x[:3]
        eps[2] = float(se2.wrap(eps[2]))
        lam = s.forgetting
        if not flat_free and not heading_free:
            # residual covariance matching: E[εε] = R - P⁺
            self._res_sum = lam * self._res_sum + eps ** 2 + np.diag(self.P[:3, :3])
            self._rm_sum = lam * self._rm_sum + rm_diag
            self._w = lam * self._w + 1.0
            self.r_scale = np.maximum(s.r_floor, (self._res_sum + s.r_init * 3 * rm_diag) /
                                      (self._rm_sum + 3 * rm_diag))
        if not heading_free:
            self._structure(z[2])
        return self.x[:3].copy()

    def _structure(self, z_heading: float) -> None:
        """The heading's random noise per cm from the long-lag structure function of match − odometry."""
        s = self.settings
        # match heading minus odometry heading, kept continuous across ±π
        h = float(se2.wrap(z_heading - self._odo_heading))
        if self._last_h is not None:
            h = self._last_h + float(se2.wrap(h - self._last_h))
        self._last_h = h
        self._history.append((self._travel, self._odo_heading, h))
        if len(self._history) <= s.lag:
            return
        t0, o0, h0 = self._history[0]
        dsum = self._travel - t0
        if dsum <= 0.0:
            return
        # what the learnt errors explain is not noise
        resid = (h - h0) - float(self.x[4]) * (self._odo_heading - o0) - float(self.x[5]) * dsum
        lam = s.forgetting
        self._sf_sum = lam * self._sf_sum + resid * resid
        self._sf_ds = lam * self._sf_ds + dsum
        self._sf_n = lam * self._sf_n + 1.0
        # 2 r: twice the match's heading variance, as learnt
        r = self.r_scale[2] * self._rm_mean(2)
        q = (self._sf_sum - 2.0 * r * self._sf_n) / max(self._sf_ds, 1e-9)
        self.q_heading = max(s.heading_var_floor, q)

    def _rm_mean(self, i: int) -> float:
        """The matcher's mean variance of component ``i`` over the forgetting window."""
        return self._rm_sum[i] / self._w if self._w > 0 else 0.0

