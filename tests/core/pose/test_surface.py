"""Point-to-line refinement on per-cell moments: exact on clean lines, the prior along a corridor, honest covariance."""

import math

import numpy as np
import pytest

from irmap_gui.core.pose import se2
from irmap_gui.core.pose.surface import SurfaceMap, _patch, refine


def _room_points(pose, rng=None, noise_cm=0.0, n=400):
    """End points (robot frame) of a scan of a 400 x 300 cm box (walls x=0, x=400, y=0, y=300) from ``pose``."""
    x, y, t = pose
    ang = np.linspace(-math.pi, math.pi, n, endpoint=False)
    pts = []
    for a in ang:
        dx, dy = math.cos(t + a), math.sin(t + a)
        ds = []
        if dx > 1e-9:
            ds.append((400 - x) / dx)
        if dx < -1e-9:
            ds.append(-x / dx)
        if dy > 1e-9:
            ds.append((300 - y) / dy)
        if dy < -1e-9:
            ds.append(-y / dy)
        d = min(ds) + (rng.normal(0, noise_cm) if rng is not None and noise_cm else 0.0)
        pts.append((d * math.cos(a), d * math.sin(a)))
    return np.array(pts)


def _corridor_points(pose, n=200):
    """A corridor of two walls y=0 and y=100, infinite along x: no end in view."""
    x, y, t = pose
    ang = np.linspace(-math.pi, math.pi, n, endpoint=False)
    pts = []
    for a in ang:
        dy = math.sin(t + a)
        if abs(dy) < 0.2:
            continue
        d = ((100 - y) if dy > 0 else -y) / dy
        pts.append((d * math.cos(a), d * math.sin(a)))
    return np.array(pts)


def _surface(points_at):
    s = SurfaceMap(5.0)
    for p in points_at:
        pts = p[1]
        s.add(p[0], pts, np.full(len(pts), 1.0))
    return s


def test_the_patch_is_the_brute_force_line_fit_of_its_points():
    rng = np.random.default_rng(3)
    s = SurfaceMap(5.0)
    # a line at 30 deg through (52, 37), points spread along it and a little across
    u = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    nrm = np.array([-u[1], u[0]])
    along = rng.uniform(-9, 9, 80)
    across = rng.normal(0, 0.4, 80)
    P = np.array([52.0, 37.0]) + along[:, None] * u + across[:, None] * nrm
    w = rng.uniform(0.5, 2.0, 80)
    s.add((0.0, 0.0, 0.0), P, 1.0 / np.sqrt(w))
    r = int(math.floor((37.0 - s.y0_cm) / 5.0))
    q = int(math.floor((52.0 - s.x0_cm) / 5.0))
    out = np.zeros(7)
    assert _patch(s.m, r, q, 2, 5.0, out)
    # brute force over the points inside the 5 x 5 patch, weighted
    cx0 = s.x0_cm + (q + 0.5) * 5.0
    cy0 = s.y0_cm + (r + 0.5) * 5.0
    pr = np.floor((P[:, 1] - s.y0_cm) / 5.0).astype(int)
    pq = np.floor((P[:, 0] - s.x0_cm) / 5.0).astype(int)
    inside = (np.abs(pr - r) <= 2) & (np.abs(pq - q) <= 2)
    Pi, wi = P[inside], w[inside]
    mean = (Pi * wi[:, None]).sum(0) / wi.sum()
    C = ((Pi - mean).T * wi) @ (Pi - mean) / wi.sum()
    ev, vec = np.linalg.eigh(C)
    assert out[0] + cx0 == pytest.approx(mean[0], abs=1e-9)
    assert out[1] + cy0 == pytest.approx(mean[1], abs=1e-9)
    assert out[4] == pytest.approx(ev[0], abs=1e-9)
    assert out[5] == pytest.approx(ev[1], abs=1e-9)
    assert abs(abs(out[2] * vec[0, 0] + out[3] * vec[1, 0]) - 1.0) < 1e-9  # the normal is the small axis
    assert out[6] == inside.sum()


@pytest.mark.parametrize("off", [(4.0, -3.0, 2.0), (-6.0, 5.0, -3.0), (2.0, 7.0, 4.0)])
def test_recovers_a_known_offset_exactly_on_clean_lines(off):
    poses = [(100.0 + 20 * k, 120.0 + 5 * k, math.radians(10 * k)) for k in range(8)]
    s = _surface([(p, _room_points(p)) for p in poses])
    true = np.array([210.0, 160.0, math.radians(25.0)])
    pts = _room_points(true)
    start = true + np.array([off[0], off[1], math.radians(off[2])])
    pose, cov, used = refine(s, pts, np.full(len(pts), 1.0), start, start, np.diag([100.0, 100.0, 0.1]),
                             iterations=20)
    assert used > 100
    e = se2.between(true, pose)
    # corners and cell edges aside, the points lie on the lines: sub-millimetre, hundredths of a degree
    assert math.hypot(e[0], e[1]) < 0.1
    assert abs(math.degrees(e[2])) < 0.02
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_along_a_corridor_the_prior_decides():
    poses = [(50.0 * k, 50.0, 0.0) for k in range(10)]
    s = _surface([(p, _corridor_points(p)) for p in poses])
    true = np.array([230.0, 50.0, 0.0])
    pts = _corridor_points(true)
    # the prior is 12 cm ahead and 4 cm to the side: across, the walls correct it; along, nothing does
    prior = true + np.array([12.0, 4.0, 0.0])
    pose, cov, used = refine(s, pts, np.full(len(pts), 1.0), prior, prior, np.diag([25.0, 25.0, 1e-3]))
    assert used > 50
    assert pose[0] == pytest.approx(prior[0], abs=0.05)
    assert abs(pose[1] - true[1]) < 0.1
    # the covariance says so: along the corridor it is the prior's, across it far smaller
    assert cov[0, 0] == pytest.approx(25.0, rel=0.05)
    assert cov[1, 1] < 0.05 * 25.0


def test_no_lines_no_result():
    s = SurfaceMap(5.0)
    pts = np.array([[100.0, 0.0], [0.0, 100.0]])
    pose, cov, used = refine(s, pts, np.ones(2), (1.0, 2.0, 0.1), (1.0, 2.0, 0.1), np.eye(3))
    assert used == 0 and np.allclose(pose, (1.0, 2.0, 0.1))
    # points that fall where nothing was seen are not used either
    s.add((0.0, 0.0, 0.0), _room_points((200.0, 150.0, 0.0)), np.ones(400))
    far = np.array([[5000.0, 5000.0]] * 20)
    assert refine(s, far, np.ones(20), (200.0, 150.0, 0.0), (200.0, 150.0, 0.0), np.eye(3))[2] == 0


def test_the_grid_grows_and_keeps_what_it_had():
    s = SurfaceMap(5.0, max_cells=2000)
    a = _room_points((200.0, 150.0, 0.0))
    s.add((0.0, 0.0, 0.0), a + [200.0, 150.0], np.ones(len(a)))
    before = s.m[0].sum(), s.m[6].sum()
    s.add((-3000.0, 2000.0, 0.3), a, np.ones(len(a)))  # far away: the grid grows to the left and up
    assert s.m[6].sum() == before[1] + len(a)
    assert s.m[0].sum() == pytest.approx(before[0] + len(a))
    # an absurd pose is not added (the grid would exceed max_cells)
    n = s.m[6].sum()
    s.add((1e7, 0.0, 0.0), a, np.ones(len(a)))
    assert s.m[6].sum() == n and s.n_scans == 3


def test_the_covariance_matches_the_spread_of_noisy_scans():
    rng = np.random.default_rng(11)
    sig = 1.0
    poses = [(100.0 + 20 * k, 120.0 + 5 * k, math.radians(10 * k)) for k in range(30)]
    s = SurfaceMap(5.0)
    for p in poses:
        pts = _room_points(p, rng, sig)
        s.add(p, pts, np.full(len(pts), sig))
    true = np.array([210.0, 160.0, math.radians(25.0)])
    est, covs = [], []
    big = np.diag([1e4, 1e4, 1.0])
    for _ in range(60):
        pts = _room_points(true, rng, sig, n=120)
        pose, cov, used = refine(s, pts, np.full(len(pts), sig), true, true, big, iterations=15)
        est.append(se2.between(true, pose))
        covs.append(cov)
    e = np.array(est)
    C = np.mean(covs, axis=0)
    # the predicted spread is that of the estimates, within what 60 draws can tell (a factor of about 1.5)
    for k in range(3):
        ratio = e[:, k].std() / math.sqrt(C[k, k])
        assert 0.6 < ratio < 1.6, (k, ratio)


def test_one_gauss_newton_step_nearly_solves_a_small_offset():
    # near the optimum the problem is nearly linear: a right Jacobian takes one step to it, a wrong one does not
    poses = [(100.0 + 20 * k, 120.0 + 5 * k, math.radians(10 * k)) for k in range(8)]
    s = _surface([(p, _room_points(p)) for p in poses])
    true = np.array([210.0, 160.0, math.radians(25.0)])
    pts = _room_points(true)
    start = true + np.array([0.8, -0.6, math.radians(0.6)])
    pose, _, _ = refine(s, pts, np.full(len(pts), 1.0), start, start, np.diag([1e4, 1e4, 1.0]), iterations=1)
    e0 = se2.between(true, start)
    e1 = se2.between(true, pose)
    assert abs(e1[2]) < 0.03 * abs(e0[2])
    assert math.hypot(e1[0], e1[1]) < 0.03 * math.hypot(e0[0], e0[1])
