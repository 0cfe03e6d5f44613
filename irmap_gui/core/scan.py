"""The data that flows from the wire to the mapper: a pose and a scan."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pose:
    """Robot pose in the world frame: cm, cm, radians (counter-clockwise)."""

    x_cm: float
    y_cm: float
    theta_rad: float

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.x_cm, self.y_cm, self.theta_rad))


@dataclass(frozen=True, eq=False)
class Scan:
    """One scan of the PB9-01 paired with the robot pose at its device time.

    Attributes
    ----------
    seq : int
        Sequence number from the device.
    t_s : float
        Device time of the scan in seconds.
    ranges_cm : (n_beams,) ndarray of float
        Raw readings in cm, beam 0 rightmost; NaN marks "no return".
    pose : Pose or None
        Robot pose interpolated at ``t_s``; None until odometry is known.
    host_t_s : float
        Host receive time (seconds since the epoch), NaN if unknown.
    """

    seq: int
    t_s: float
    ranges_cm: np.ndarray
    pose: Pose | None = None
    host_t_s: float = float("nan")

    def __post_init__(self):
        r = np.array(self.ranges_cm, dtype=float)
        r.setflags(write=False)
        object.__setattr__(self, "ranges_cm", r)
