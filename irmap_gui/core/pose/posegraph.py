"""A 2D pose graph, optimised with gtsam.

Nodes are the scans' poses (x_cm, y_cm, theta_rad); edges are relative
poses with covariances: consecutive scans (from odometry or the tracker)
and loop closures (from :mod:`irmap_gui.core.pose.loop_closure`). The
solver is gtsam's Levenberg-Marquardt on ``Pose2`` between-factors, with
the first pose held by a tight prior and, optionally, a Huber kernel on the
loop closures so that one false closure cannot bend the whole run.

gtsam is imported inside :meth:`PoseGraph.optimize` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from irmap_gui.core.pose import se2

EDGE_KINDS = ("odometry", "loop")


@dataclass(frozen=True)
class Edge:
    """A measured relative pose: ``j`` seen from ``i`` (``se2.between``)."""

    i: int
    j: int
    measurement: np.ndarray
    covariance: np.ndarray
    kind: str = "odometry"
    score: float = math.nan


def odometry_covariance(increment, scale_std: float = 0.02, drift_std_deg_per_m: float = 1.0,
                        turn_std: float = 0.02, floor=(0.05, 0.05, 1e-4)) -> np.ndarray:
    """Covariance of a relative pose from an odometry error model (cm, cm, rad)."""
    ds = math.hypot(float(increment[0]), float(increment[1]))
    sd = scale_std * ds
    sth = math.radians(drift_std_deg_per_m) * ds / 100.0 + turn_std * abs(float(increment[2]))
    return np.diag([max(sd, floor[0]) ** 2, max(0.5 * sd, floor[1]) ** 2, max(sth, floor[2]) ** 2])


class PoseGraph:
    """Poses and relative-pose constraints.

    Parameters
    ----------
    poses : (N, 3) array_like
        Initial estimates (also the linearisation point).
    """

    def __init__(self, poses):
        self.poses = np.array(poses, dtype=float).reshape(-1, 3)
        self.edges: list[Edge] = []
        #: The graph's error (half the sum of squared whitened residuals) at the last optimum.
        self.error = math.nan

    def __len__(self) -> int:
        return len(self.poses)

    def add_edge(self, i: int, j: int, measurement, covariance, kind: str = "odometry",
                 score: float = math.nan) -> Edge:
        n = len(self.poses)
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise ValueError(f"pose graph edge {i} -> {j}: indices must differ and lie in 0..{n - 1}")
        if kind not in EDGE_KINDS:
            raise ValueError(f"pose graph edge kind must be one of {EDGE_KINDS}, got {kind!r}")
        m = np.asarray(measurement, dtype=float).reshape(3)
        c = np.asarray(covariance, dtype=float).reshape(3, 3)
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(c))):
            raise ValueError(f"pose graph edge {i} -> {j}: measurement and covariance must be finite")
        c = 0.5 * (c + c.T)
        if np.linalg.eigvalsh(c)[0] <= 0.0:
            raise ValueError(f"pose graph edge {i} -> {j}: covariance must be positive definite")
        e = Edge(int(i), int(j), m, c, kind, float(score))
        self.edges.append(e)
        return e

    def add_odometry_chain(self, odometry=None, **model) -> None:
        """An edge between every pair of consecutive poses, measured from
        ``odometry`` ((N, 3), default the graph's own poses), with
        :func:`odometry_covariance` (keywords go to it)."""
        P = self.poses if odometry is None else np.asarray(odometry, dtype=float).reshape(-1, 3)
        if len(P) != len(self.poses):
            raise ValueError(f"odometry chain: {len(P)} poses for a graph of {len(self.poses)}")
        for k in range(len(P) - 1):
            d = se2.between(P[k], P[k + 1])
            self.add_edge(k, k + 1, d, odometry_covariance(d, **model), "odometry")

    def optimize(self, *, robust_loops: bool = True, huber_k: float = 1.345,
                 prior_sigma=(0.1, 0.1, 1e-4), max_iterations: int = 100) -> np.ndarray:
        """(N, 3) optimised poses (the first held at its initial estimate).

        Raises
        ------
        ImportError
            When gtsam is not installed, with the package to install.
        """
        try:
            import gtsam
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("the pose graph needs gtsam (pip install 'gtsam>=4.3')") from exc
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        for k, p in enumerate(self.poses):
            values.insert(k, gtsam.Pose2(float(p[0]), float(p[1]), float(p[2])))
        p0 = self.poses[0]
        graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(float(p0[0]), float(p0[1]), float(p0[2])),
                                         gtsam.noiseModel.Diagonal.Sigmas(np.asarray(prior_sigma, dtype=float))))
        for e in self.edges:
            noise = gtsam.noiseModel.Gaussian.Covariance(e.covariance)
            if robust_loops and e.kind == "loop":
                noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), noise)
            m = e.measurement
            graph.add(gtsam.BetweenFactorPose2(e.i, e.j, gtsam.Pose2(float(m[0]), float(m[1]), float(m[2])),
                                               noise))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(int(max_iterations))
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        self.error = float(graph.error(result))
        out = np.empty_like(self.poses)
        for k in range(len(self.poses)):
            q = result.atPose2(k)
            out[k] = (q.x(), q.y(), q.theta())
        return out
