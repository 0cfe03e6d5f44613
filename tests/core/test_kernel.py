"""The compiled mapping kernel (the irmap_gui.core.kernels package): beam traversal, one-beam
updates equal to the sensor model, one kernel for step and run, determinism."""

import math
import os

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from irmap_gui.core import kernels
from irmap_gui.core.corrector import PAPER_CORRECTOR
from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.sensor_model import ray_likelihood_ratios
from irmap_gui.core.spec import MountPose, PB9_01

N_BEAMS = 91


def brute_force_cells(u0, v0, du, dv, t_end_cells, r_max_cells, half, closed=True):
    """Cells whose closed square meets the segment from (u0, v0) of length
    t_end_cells along (du, dv) (all in cell units), found by clipping the
    segment against every square of the window (Liang-Barsky), kept when the
    centre is closer than r_max. ``closed=False``: only cells that the segment
    crosses over a positive length, plus the one it starts in."""
    out = set()
    if math.hypot(math.floor(u0) + 0.5 - u0, math.floor(v0) + 0.5 - v0) < r_max_cells:
        out.add((math.floor(v0), math.floor(u0)))
    c0, r0 = math.floor(u0), math.floor(v0)
    for i in range(r0 - half - 1, r0 + half + 2):
        for j in range(c0 - half - 1, c0 + half + 2):
            t_lo, t_hi = 0.0, t_end_cells
            ok = True
            for p0, d, lo, hi in ((u0, du, j, j + 1), (v0, dv, i, i + 1)):
                if d == 0.0:
                    if not (lo <= p0 <= hi if closed else lo < p0 < hi):
                        ok = False
                    continue
                ta, tb = (lo - p0) / d, (hi - p0) / d
                if ta > tb:
                    ta, tb = tb, ta
                t_lo, t_hi = max(t_lo, ta), min(t_hi, tb)
            if ok and (t_lo <= t_hi if closed else t_lo < t_hi) and math.hypot(j + 0.5 - u0, i + 0.5 - v0) < r_max_cells:
                out.add((i, j))
    return out


@settings(max_examples=60, deadline=None)
@given(u0=st.floats(100.0, 101.0), v0=st.floats(100.0, 101.0), phi=st.floats(-math.pi, math.pi),
       t_end=st.floats(0.0, 300.0))
@example(u0=100.3, v0=100.8, phi=0.7, t_end=300.0)  # a generic beam, always tried
@pytest.mark.slow
def test_traversal_matches_brute_force(u0, v0, phi, t_end):
    cell, r_max = 5.0, 300.0
    du, dv = math.cos(phi), -math.sin(phi)
    m = 200
    rows, cols = np.empty(m, np.int64), np.empty(m, np.int64)
    rs = np.empty(m)
    n = kernels.trace_beam(u0, v0, du, dv, t_end, cell, r_max, 0, 400, 0, 400, rows, cols, rs)
    got = list(zip(rows[:n].tolist(), cols[:n].tolist()))
    assert len(set(got)) == len(got), "a cell is visited twice"
    closed = brute_force_cells(u0, v0, du, dv, t_end / cell, r_max / cell, 61)
    crossed = brute_force_cells(u0, v0, du, dv, t_end / cell, r_max / cell, 61, closed=False)
    # the two differ only where the line grazes a corner or ends on an edge;
    # the traversal takes every cell crossed and no cell it does not touch
    assert crossed <= set(got) <= closed
    # centre distances are the Euclidean ones, in cm
    np.testing.assert_allclose(rs[:n], cell * np.hypot(cols[:n] + 0.5 - u0, rows[:n] + 0.5 - v0), rtol=1e-12)


def test_axis_parallel_beams_are_traversed():
    m = 200
    rows, cols = np.empty(m, np.int64), np.empty(m, np.int64)
    rs = np.empty(m)
    for du, dv in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
        n = kernels.trace_beam(100.3, 100.6, du, dv, 52.0, 5.0, 300.0, 0, 400, 0, 400, rows, cols, rs)
        # 52 cm = 10.4 cells from inside the first cell: 11 or 12 cells
        want = brute_force_cells(100.3, 100.6, du, dv, 52.0 / 5.0, 60.0, 61)
        assert set(zip(rows[:n].tolist(), cols[:n].tolist())) == want


def _one_beam_mapper(**kw):
    s = MapperSettings(correction="raw", no_return="skip", clamp_logodds=(-50.0, 50.0), **kw)
    return Mapper(s, spec=PB9_01)


@settings(max_examples=40, deadline=None)
@given(x=st.floats(330.0, 1400.0), y=st.floats(-1400.0, -330.0), theta=st.floats(-math.pi, math.pi),
       beam=st.integers(0, N_BEAMS - 1), z=st.floats(8.0, 299.0), alpha=st.floats(0.0, 0.9),
       seed=st.integers(0, 2**32 - 1))
def test_one_beam_step_adds_log_of_the_sensor_model(x, y, theta, beam, z, alpha, seed):
    m = _one_beam_mapper(alpha=alpha)
    rng = np.random.default_rng(seed)
    # a prior map with varied evidence, so the model sees p != 0.5
    m.grid.log_odds[:] = rng.uniform(-4.0, 4.0, m.grid.shape)
    before = m.grid.log_odds.copy()
    p_before = m.grid.probability()
    ranges = np.full(N_BEAMS, np.nan)
    ranges[beam] = z
    rows, cols, r = m.beam_cells((x, y, theta), beam, z)
    region = m.step((x, y, theta), ranges)
    assert not m.last_grew
    want = np.log(ray_likelihood_ratios(r, z, p_before[rows, cols], alpha, 300.0))
    got = m.grid.log_odds[rows, cols] - before[rows, cols]
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    changed = np.zeros(m.grid.shape, bool)
    changed[rows, cols] = True
    np.testing.assert_array_equal(m.grid.log_odds[~changed], before[~changed])
    assert np.all(m.grid.counts[changed] == 1) and np.all(m.grid.counts[~changed] == 0)
    # the region is the bounding box of what changed
    assert region == (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1)


def _end_cell(m, pose, beam, z):
    sx, sy, t = m.sensor_pose(pose)
    a = t + m.spec.beam_angles_rad[beam] + m.mount.theta_rad
    return m.grid.world_to_cell(sx + z * math.cos(a), sy + z * math.sin(a))


@pytest.mark.parametrize("mapping", ["bayes", "inverse", "direct"])
@settings(max_examples=40, deadline=None)
@given(x=st.floats(200.0, 1500.0), y=st.floats(-1500.0, -200.0), theta=st.floats(-math.pi, math.pi),
       beam=st.integers(0, N_BEAMS - 1), z=st.floats(5.0, 297.0))
def test_cell_containing_the_reading_is_updated(mapping, x, y, theta, beam, z):
    m = _one_beam_mapper(mapping=mapping)
    ranges = np.full(N_BEAMS, np.nan)
    ranges[beam] = z
    m.step((x, y, theta), ranges)
    i, j = _end_cell(m, (x, y, theta), beam, z)
    r_centre = math.dist(m.grid.cell_to_world(i, j), m.sensor_pose((x, y, theta))[:2])
    if r_centre >= 300.0:
        return  # beyond R_max: never touched (its own test)
    assert m.grid.counts[i, j] == 1
    if mapping != "bayes":
        # the hit is the end-point cell, and only it
        hi = m.grid.log_odds.max()
        assert m.grid.log_odds[i, j] == hi > 0
        assert np.count_nonzero(m.grid.log_odds == hi) == 1


def test_cells_at_or_beyond_r_max_are_never_touched():
    m = _one_beam_mapper()
    rng = np.random.default_rng(3)
    sensor = []
    for _ in range(30):
        pose = (rng.uniform(400, 1300), rng.uniform(-1300, -400), rng.uniform(-3, 3))
        m.step(pose, rng.uniform(250, 299.9, N_BEAMS))
        sensor.append(m.sensor_pose(pose)[:2])
    rows, cols = np.nonzero(m.grid.counts)
    x, y = m.grid.cell_to_world(rows, cols)
    near = np.zeros(rows.size, bool)
    for sx, sy in sensor:
        near |= np.hypot(x - sx, y - sy) < 300.0
    assert near.all()


def _random_path(n, seed, n_beams=N_BEAMS, lo=10.0, hi=300.0):
    rng = np.random.default_rng(seed)
    xy = np.array([875.0, -875.0]) + np.cumsum(rng.normal(0, 8.0, (n, 2)), axis=0)
    theta = np.cumsum(rng.normal(0, 0.1, n))
    poses = np.column_stack([xy, theta])
    ranges = rng.uniform(lo, hi, (n, n_beams))
    ranges[rng.random((n, n_beams)) < 0.05] = np.nan
    return poses, ranges


@pytest.mark.parametrize("mapping", ["bayes", "inverse", "direct"])
def test_step_and_run_use_one_kernel_bit_for_bit(mapping):
    poses, ranges = _random_path(60, seed=1)
    a = Mapper(MapperSettings(mapping=mapping), spec=PB9_01)
    for p, r in zip(poses, ranges):
        a.step(p, r)
    b = Mapper(MapperSettings(mapping=mapping), spec=PB9_01)
    b.run(poses, ranges)
    np.testing.assert_array_equal(a.grid.log_odds, b.grid.log_odds)
    np.testing.assert_array_equal(a.grid.counts, b.grid.counts)
    assert a.stats == b.stats
    np.testing.assert_array_equal(a.last_corrected_cm, b.last_corrected_cm)
    ra, la = a.local_map()
    rb, lb = b.local_map()
    assert ra == rb
    np.testing.assert_array_equal(la, lb)


def test_same_inputs_same_map_bit_for_bit():
    poses, ranges = _random_path(100, seed=2)
    maps = []
    for _ in range(2):
        m = Mapper(spec=PB9_01)
        m.run(poses[:50], ranges[:50])
        m.run(poses[50:], ranges[50:])
        maps.append((m.grid.log_odds.copy(), m.grid.counts.copy()))
    np.testing.assert_array_equal(maps[0][0], maps[1][0])
    np.testing.assert_array_equal(maps[0][1], maps[1][1])


def test_compiled_corrector_matches_the_network():
    raw = np.linspace(1.0, 600.0, 2000)
    out = np.empty_like(raw)
    c = PAPER_CORRECTOR
    kernels.nn_correct_cm(raw, np.asarray(c.W1), np.asarray(c.b1), np.asarray(c.W2),
                          np.asarray(c.b2), np.asarray(c.W3), c.b3, out)
    np.testing.assert_allclose(out, c.correct_cm(raw), rtol=1e-12)


def test_local_map_is_the_scans_evidence():
    poses, ranges = _random_path(5, seed=4)
    m = Mapper(MapperSettings(clamp_logodds=(-50.0, 50.0)), spec=PB9_01)
    m.run(poses[:4], ranges[:4])
    before = m.grid.log_odds.copy()
    m.step(poses[4], ranges[4])
    region, local = m.local_map()
    assert local.shape == (121, 121)
    diff = m.grid.log_odds - before
    lo, hi = m.settings.clamp_logodds
    want = np.clip(before[region.slices] + local, lo, hi) - before[region.slices]
    np.testing.assert_allclose(diff[region.slices], want, rtol=1e-12, atol=1e-12)
    assert np.count_nonzero(local) > 500
    outside = np.ones(m.grid.shape, bool)
    outside[region.slices] = False
    assert np.all(diff[outside] == 0)


def test_side_mounted_sensor_window_is_centred_on_the_sensor():
    # no_return='pass': a reading that corrects to >= R_max still reaches to R_max
    m = Mapper(MapperSettings(mount=MountPose(0.0, 40.0, math.pi / 2), no_return="pass"), spec=PB9_01)
    pose = (875.0, -875.0, 0.0)
    w = m.window(pose)
    i, j = m.grid.world_to_cell(875.0, -835.0)
    assert (w.row0 + w.row1 - 1) // 2 == i and (w.col0 + w.col1 - 1) // 2 == j
    m.step(pose, np.full(N_BEAMS, 299.0))
    rows, cols = np.nonzero(m.grid.counts)
    assert rows.min() >= w.row0 and rows.max() < w.row1
    assert cols.min() >= w.col0 and cols.max() < w.col1
    # the sensor looks to the robot's left (+y): all cells above the sensor row
    assert rows.max() <= i


def test_vectorised_exp_is_within_one_ulp_of_libm():
    rng = np.random.default_rng(7)
    x = np.concatenate([-rng.uniform(0.0, 760.0, 20000), -rng.uniform(700.0, 746.0, 5000),
                        rng.uniform(0.0, 60.0, 5000),  # exp(-L) for p(o), |L| <= 50
                        [0.0, -0.0, -1e-300, -708.0, -708.39, -709.0, -745.1, -745.2, -745.3, -800.0]])
    out = np.empty_like(x)
    kernels.exp_array(x, x.size, out, np.empty(x.size, np.int64))
    want = np.array([math.exp(v) for v in x])
    normal = want >= np.finfo(float).tiny
    ulps = np.abs(out[normal] - want[normal]) / np.spacing(want[normal])
    assert ulps.max() <= 1.0
    # subnormal results and underflow: exactly what math.exp gives
    np.testing.assert_array_equal(out[~normal], want[~normal])
    assert out[-1] == 0.0 and np.all(out[x == 0.0] == 1.0)


def test_vectorised_log_is_within_one_ulp_of_libm_on_the_products_range():
    """The merge's log of each cell's product of ratios, which lies in
    [1e-280, 1e280]: within one ulp of math.log (and of an extended-precision
    reference), exact at 1 and at powers of two."""
    rng = np.random.default_rng(5)
    x = np.concatenate([10.0 ** rng.uniform(-280.0, 280.0, 20000),
                        1.0 + rng.uniform(-1e-3, 1e-3, 5000),  # near 1, where log is smallest
                        rng.uniform(0.5, 2.0, 5000),
                        [1.0, 2.0, 0.5, 1e-280, 1e280, np.nextafter(1.0, 2.0),
                         np.nextafter(1.0, 0.0), math.sqrt(2.0), math.sqrt(0.5)]])
    out = np.empty_like(x)
    kernels.log_array(x, x.size, out, np.empty(x.size, np.int64))
    want = np.array([math.log(v) for v in x])
    ok = want != 0.0
    assert np.max(np.abs(out[ok] - want[ok]) / np.spacing(np.abs(want[ok]))) <= 1.0
    ref = np.log(x.astype(np.longdouble))
    err = np.abs(out[ok].astype(np.longdouble) - ref[ok]) / np.spacing(np.abs(want[ok]))
    assert float(err.max()) <= 1.0
    assert out[x == 1.0][0] == 0.0
    np.testing.assert_array_equal(out[-8:-6], [math.log(2.0), -math.log(2.0)])


def test_bench_json_has_the_figures(capsys):
    import json

    from irmap_gui.cli import main

    assert main(["bench", "--json", "--scans", "40", "--repeats", "1"]) == 0
    res = json.loads(capsys.readouterr().out)
    for key in ("scans_per_s", "scans_per_s_3501", "scans_per_s_step", "scans_per_s_cpu"):
        assert res[key] > 0
    assert res["beams"] == 91 and res["grid"] == [351, 351] and res["grid_3501"] == [3501, 3501]
    assert 1000 < res["beam_cells_per_scan"] < 10000
    share = res["python_share_while_mapping"]
    assert share is None if len(os.sched_getaffinity(0)) < 2 else 0.0 < share < 2.0
    assert main(["bench", "--scans", "3"]) == 2  # too few: a one-line error
    assert "at least 10" in capsys.readouterr().err


def test_scaled_gaussians_are_exp_times_a_power_of_two():
    """eq12_ratios' Gaussians are exp(x) 2^GAUSS_SCALE (a factor common to both
    likelihoods, which keeps their terms out of the slow subnormal range):
    bit for bit exp_array's values scaled down to x = -708, within one ulp of
    an extended-precision reference below (where exp(x) itself is subnormal),
    and exactly 0 where exp underflows to 0."""
    rng = np.random.default_rng(11)
    x = np.concatenate([-rng.uniform(0.0, 760.0, 20000), -rng.uniform(700.0, 746.0, 5000),
                        [0.0, -0.0, -1e-300, -708.0, -708.39, -709.0, -745.1, -745.2, -745.3,
                         -800.0, -math.inf]])
    got = np.empty_like(x)
    kernels.gauss_array(x, x.size, got)
    plain = np.empty_like(x)
    kernels.exp_array(x, x.size, plain, np.empty(x.size, np.int64))
    s = kernels.GAUSS_SCALE
    # down to -708 both use the same polynomial; below, exp_array calls libm
    same = x >= -708.0
    np.testing.assert_array_equal(got[same], np.ldexp(plain[same], s))
    zero = x <= kernels.EXP_UNDERFLOW
    assert np.all(got[zero] == 0.0) and np.all(plain[zero] == 0.0)
    sub = ~same & ~zero
    assert np.count_nonzero(plain[sub] < np.finfo(float).tiny) > 100
    want = np.ldexp(np.exp(x[sub].astype(np.longdouble)), s).astype(np.float64)
    assert np.max(np.abs(got[sub] - want) / np.spacing(want)) <= 1.0
    assert np.all(got[x == 0.0] == 2.0 ** s)


def test_subnormal_gaussians_keep_their_precision():
    """A beam whose every Gaussian is subnormal in double precision (the cells
    lie 37-38 sigma short of the reading): the ratios still match the model
    computed with the common factor taken out, to 1e-12; before the scaling
    they kept only a few bits."""
    z = 60.0
    a, b, c = (0.0001, -0.0017, 0.7544)
    sigma = (a * z + b) * z + c
    r = z - sigma * np.array([38.5, 38.4, 38.3, 38.2])
    p = np.array([0.3, 0.6, 0.9, 0.2])
    e = -0.5 * ((r - z) / sigma) ** 2
    assert np.all((e > kernels.EXP_UNDERFLOW) & (e < -708.0))
    got = ray_likelihood_ratios(r, z, p, 0.1, 300.0)
    # reference: the O(n^2) eq. 12 in extended precision with g_k / g_0
    ld = np.longdouble
    g = np.exp((e - e[0]).astype(ld))
    pdet = 1 - (r.astype(ld) / ld(300.0)) ** 2
    h = p * pdet + (1 - p) * ld(0.1) * pdet
    want = []
    for j in range(r.size):
        lik = []
        for hj in (pdet[j], ld(0.1) * pdet[j]):
            H = h.copy()
            H[j] = hj
            lik.append(sum(g[k] * H[k] * np.prod(1 - H[:k]) for k in range(r.size)))
        want.append(lik[0] / lik[1])
    np.testing.assert_allclose(got, np.array(want, dtype=np.float64), rtol=1e-12)


def test_every_kernel_is_compiled_cached_exact_and_without_the_gil():
    """The GUI's worker thread maps while the GUI thread draws: a kernel that
    held the GIL would stall the display for the whole call."""
    from numba.core.caching import NullCache
    from numba.core.registry import CPUDispatcher

    import importlib
    import pkgutil

    dispatchers = {}
    for info in pkgutil.iter_modules(kernels.__path__):
        module = importlib.import_module(f"{kernels.__name__}.{info.name}")
        dispatchers.update({name: obj for name, obj in vars(module).items() if isinstance(obj, CPUDispatcher)})
    assert {"map_scans_kernel", "eq12_ratios", "trace_beam", "classify_readings", "exp_array",
            "log_array", "sensor_poses", "observed_box"} <= dispatchers.keys()
    for name, d in dispatchers.items():
        opts = d.targetoptions
        assert opts.get("nogil") is True, f"{name} holds the GIL"
        assert not isinstance(d._cache, NullCache), f"{name} is not cached"
        # fused multiply-add (a*b + c rounded once) is the one fast-math
        # liberty allowed: it keeps every term and changes results by ulps
        fm = opts.get("fastmath")
        assert not fm or set(fm) == {"contract"}, f"{name} uses fastmath {fm}"
        assert not opts.get("parallel"), f"{name} starts threads"



@settings(max_examples=40, deadline=None)
@given(keys=st.lists(st.integers(0, 6), min_size=0, max_size=40), presorted=st.booleans())
def test_sort_by_distance_is_a_stable_sort(keys, presorted):
    """Sorted input (the usual case, which skips the sort) and unsorted input
    (with ties) both come out in numpy's stable order."""
    rs = np.array(sorted(keys) if presorted else keys, dtype=np.float64) * 0.5
    n = rs.size
    rows = np.arange(n, dtype=np.int64)
    cols = np.arange(n, dtype=np.int64) * 7
    want = np.argsort(rs, kind="stable")
    pad = 3  # slots past n stay as they are
    rs_b = np.concatenate([rs, np.full(pad, -1.0)])
    rows_b = np.concatenate([rows, np.full(pad, -1)])
    cols_b = np.concatenate([cols, np.full(pad, -1)])
    kernels._sort_by_distance(rows_b, cols_b, rs_b, n)
    np.testing.assert_array_equal(rs_b[:n], rs[want])
    np.testing.assert_array_equal(rows_b[:n], want)
    np.testing.assert_array_equal(cols_b[:n], want * 7)
    assert (rs_b[n:] == -1.0).all() and (rows_b[n:] == -1).all()


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 40), seed=st.integers(0, 2**31), alpha=st.floats(0.0, 0.9),
       z=st.floats(12.0, 280.0))
def test_the_kernel_computes_the_plain_eq12(n, seed, alpha, z):
    """The compiled eq. 12 against its plain numpy transcription, the printed
    O(n^2) sum and the O(n) recursion, on beams around their reading."""
    from irmap_gui.core.kernels import reference
    from irmap_gui.core.spec import SIGMA_PAPER, sigma_cm

    rng = np.random.default_rng(seed)
    sigma = float(sigma_cm(z, SIGMA_PAPER))
    r = np.sort(rng.uniform(max(z - 12 * sigma, 0.5), min(z + 2 * sigma, 299.0), n))
    p = rng.uniform(0.02, 0.98, n)
    got = ray_likelihood_ratios(r, z, p, alpha, 300.0)
    quadratic = reference.eq12_quadratic(r, z, p, alpha, 300.0, sigma)
    np.testing.assert_allclose(reference.eq12_linear(r, z, p, alpha, 300.0, sigma), quadratic, rtol=1e-9)
    np.testing.assert_allclose(got, quadratic, rtol=1e-9)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 30), seed=st.integers(0, 2**31), alpha=st.floats(0.0, 0.9))
def test_the_kernel_computes_the_plain_no_return_ratios(n, seed, alpha):
    from irmap_gui.core.kernels import reference

    rng = np.random.default_rng(seed)
    r = np.sort(rng.uniform(0.0, 300.0, n))
    p = rng.uniform(0.0, 1.0, n)
    p[rng.random(n) < 0.1] = 1.0
    got = ray_likelihood_ratios(r, float("nan"), p, alpha, 300.0)
    np.testing.assert_allclose(got, reference.no_return(r, p, alpha, 300.0), rtol=1e-12)
