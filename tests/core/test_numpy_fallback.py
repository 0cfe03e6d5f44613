"""The plain numpy kernels that map while numba compiles: the compiled kernels' map, and a
mapper that changes from one to the other mid-run goes on with the same map."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from irmap_gui.core import kernels
from irmap_gui.core import numpy_fallback as nf
from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.spec import PB9_01
from short_logs import SAMPLE_LOG

# the kernel tests' tolerance for a whole map
RTOL = ATOL = 1e-9


@pytest.fixture(scope="module")
def scans():
    from irmap_gui.store.replay import Replay

    got = [s for s in Replay(SAMPLE_LOG).iter_scans(0, 60) if s.pose is not None]
    assert len(got) > 40
    return got


@pytest.fixture
def fallback():
    nf.use_until_compiled()
    yield
    nf.compiled_ready()


def _map(settings, scans, switch_at=None):
    """Map the scans; with ``switch_at``, the plain kernels until that scan, the compiled after."""
    if switch_at is not None:
        nf.use_until_compiled()
    try:
        m = Mapper(settings, spec=PB9_01)
        for i, s in enumerate(scans):
            if i == switch_at:
                nf.compiled_ready()
            m.step(s.pose, s.ranges_cm, s.t_s)
    finally:
        nf.compiled_ready()
    return m


def test_the_codes_and_containers_are_the_kernels():
    for name in nf.CODES:
        assert getattr(nf, name) == getattr(kernels, name), name
    assert nf.KernelModel._fields == kernels.KernelModel._fields
    a, b = nf.Workspace(21, 7, 30), kernels.Workspace(21, 7, 30)
    assert nf.Workspace.__slots__ == kernels.Workspace.__slots__
    for x, y in zip(a.buffers, b.buffers, strict=True):
        assert (x.dtype, x.shape) == (y.dtype, y.shape)
    assert nf.LOG_RATIO_LIMIT == kernels.LOG_RATIO_LIMIT and nf.GAUSS_SCALE == kernels.GAUSS_SCALE
    assert nf.EXP_UNDERFLOW == kernels.EXP_UNDERFLOW


@pytest.mark.parametrize("deskew", [False, True])
@pytest.mark.parametrize("mapping", ["bayes", "inverse", "direct"])
def test_the_plain_kernels_map_what_the_compiled_ones_map(scans, mapping, deskew):
    settings = MapperSettings(mapping=mapping, deskew=deskew)
    want = _map(settings, scans)
    got = _map(settings, scans, switch_at=len(scans))  # plain all along
    assert np.array_equal(got.grid.counts, want.grid.counts)  # the same cells
    np.testing.assert_allclose(got.grid.log_odds, want.grid.log_odds, rtol=RTOL, atol=ATOL)
    assert got.stats == want.stats and got.last_region == want.last_region
    (r1, l1), (r2, l2) = got.local_map(), want.local_map()
    assert r1 == r2
    np.testing.assert_allclose(l1, l2, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("mapping", ["bayes", "inverse"])
def test_a_mapper_goes_on_with_the_compiled_kernels_once_they_are_ready(scans, mapping):
    settings = MapperSettings(mapping=mapping)
    want = _map(settings, scans)
    got = _map(settings, scans, switch_at=len(scans) // 2)
    assert np.array_equal(got.grid.counts, want.grid.counts)
    np.testing.assert_allclose(got.grid.log_odds, want.grid.log_odds, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(got.local_map()[1], want.local_map()[1], rtol=RTOL, atol=ATOL)


def test_a_batch_run_and_a_compact_state_agree(scans, fallback):
    P = np.array([(s.pose.x_cm, s.pose.y_cm, s.pose.theta_rad) for s in scans])
    R = np.array([s.ranges_cm for s in scans])
    P[3] = np.nan  # a scan skipped
    m = Mapper(MapperSettings(), spec=PB9_01)
    m.run(P, R)
    nf.compiled_ready()
    ref = Mapper(MapperSettings(), spec=PB9_01)
    ref.run(P, R)
    np.testing.assert_allclose(m.grid.log_odds, ref.grid.log_odds, rtol=RTOL, atol=ATOL)
    assert m.stats == ref.stats
    nf.use_until_compiled()
    plain_state = m.get_state(compact=True)
    nf.compiled_ready()
    state = m.get_state(compact=True)
    assert plain_state["box"] == state["box"] and plain_state["shape"] == state["shape"]


def test_readings_are_corrected_and_classed_alike():
    raw = np.array([np.nan, -1.0, 0.0, 0.05, 12.3, 12.34567, 150.0, 299.9, 300.0, 599.9, 600.0,
                    600.1, np.inf, 1e9] + list(np.linspace(1, 320, PB9_01.n_beams - 14)))
    for correction in ("nn", "raw"):
        ref = Mapper(MapperSettings(correction=correction), spec=PB9_01)
        want = ref.classify(raw)
        nf.use_until_compiled()
        try:
            got = Mapper(MapperSettings(correction=correction), spec=PB9_01).classify(raw)
        finally:
            nf.compiled_ready()
        np.testing.assert_array_equal(got[1], want[1])
        np.testing.assert_array_equal(got[0], want[0])  # the same operations: the same bits


def test_the_traversal_finds_the_kernels_cells():
    rng = np.random.default_rng(7)
    m = 200
    out_k = (np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m))
    out_p = (np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m))
    angles = np.concatenate((rng.uniform(-np.pi, np.pi, 300), np.arange(-8, 9) * np.pi / 8))
    for k, a in enumerate(angles):
        # cell corners and centres too: the ties of the traversal
        u0, v0 = (50.0, 50.0) if k % 3 == 0 else (50.5, 50.5) if k % 3 == 1 else rng.uniform(40, 60, 2)
        du, dv = np.cos(a), np.sin(a)
        args = (u0, v0, du, dv, float(rng.uniform(5, 400)), 5.0, 300.0, 0, 100, 0, 100)
        n1 = kernels.trace_beam(*args, *out_k)
        n2 = nf.trace_beam(*args, *out_p)
        assert n1 == n2
        for x, y in zip(out_k, out_p):
            np.testing.assert_array_equal(x[:n1], y[:n1])


def test_the_switch_is_per_thread_while_compiling(fallback):
    assert nf.active()
    seen = []
    with nf.compiling_here():
        seen.append(nf.active())
        t = threading.Thread(target=lambda: seen.append(nf.active()))
        t.start()
        t.join()
    assert seen == [False, True] and nf.active()
    nf.compiled_ready()
    assert not nf.active()


def test_the_sensor_poses_are_the_same_bits():
    P = np.random.default_rng(1).uniform(-500, 500, (20, 3))
    a, b = np.empty((4, 20)), np.empty((4, 20))
    kernels.sensor_poses(P, PB9_01.mount.x_cm, PB9_01.mount.y_cm, a)
    nf.sensor_poses(P, PB9_01.mount.x_cm, PB9_01.mount.y_cm, b)
    np.testing.assert_array_equal(a, b)
