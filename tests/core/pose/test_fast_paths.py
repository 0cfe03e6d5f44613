"""The tracker's compiled per-scan paths against plain numpy transcriptions, bit for bit.

The end points (tracker.points without deskew) and the hit map's counting
(HitMap.add) run in one compiled pass each; the poses a run gets must be the
ones the plain arithmetic (deskew.scan_points, se2.transform_points,
world_to_cell, np.add.at) gives, so these compare the two exactly.
"""

import math

import numpy as np

from irmap_gui.core import kernels
from irmap_gui.core.mapper import Mapper
from irmap_gui.core.pose import deskew, se2, tracker
from irmap_gui.core.pose.matcher import HIT_LOGODDS_PER_HIT, HitMap
from irmap_gui.core.spec import PB9_01, MountPose


def _scans(n=40, seed=3):
    rng = np.random.default_rng(seed)
    R = rng.uniform(-10.0, 400.0, size=(n, PB9_01.n_beams))
    R[rng.random(R.shape) < 0.15] = np.nan
    return R


def _plain_points(mapper, raw):
    corrected, kind = mapper.classify(raw)
    r = np.where(kind == kernels.BEAM_RETURN, corrected, np.nan)
    return deskew.scan_points(r, np.asarray(mapper.spec.beam_angles_rad, dtype=float), mapper.mount,
                              mapper.spec.min_range_cm, mapper.settings.r_max_cm)


def test_points_without_deskew_are_scan_points_bit_for_bit():
    for mount in (None, MountPose(7.3, -2.1, 0.37)):
        mapper = Mapper(spec=PB9_01)
        if mount is not None:
            mapper.mount = mount
        tr = tracker.PoseTracker(mapper, tracker.TrackerSettings())
        for raw in _scans():
            fast, plain = tr.points(raw), _plain_points(mapper, raw)
            assert fast.shape == plain.shape and fast.shape[0] > 10
            assert np.array_equal(fast, plain)


def _plain_add(hm, pose, P):
    P = np.asarray(P, dtype=float).reshape(-1, 2)
    P = P[np.all(np.isfinite(P), axis=1)]
    hm.n_scans += 1
    if len(P) == 0:
        return
    wx, wy = se2.transform_points(pose, P)
    g = hm.grid
    r, q = g.world_to_cell(wx, wy)
    dr, dq = g.grow_to_include(int(r.min()), int(r.max()) + 1, int(q.min()), int(q.max()) + 1,
                               max_cells=hm.max_cells)
    np.add.at(g.log_odds, (r + dr, q + dq), HIT_LOGODDS_PER_HIT)


def test_hit_map_counts_as_the_plain_arithmetic():
    rng = np.random.default_rng(5)
    fast, plain = HitMap(5.0, -30.0, 40.0, shape=(16, 16)), HitMap(5.0, -30.0, 40.0, shape=(16, 16))
    for k in range(60):
        pose = np.array([rng.uniform(-300, 300), rng.uniform(-300, 300), rng.uniform(-math.pi, math.pi)])
        P = rng.uniform(-300.0, 300.0, size=(int(rng.integers(0, 90)), 2))
        P[rng.random(P.shape) < 0.05] = np.nan
        fast.add(pose, P)
        _plain_add(plain, pose, P)
    g, h = fast.grid, plain.grid
    assert g.log_odds.shape == h.log_odds.shape and g.log_odds.shape[0] > 64
    assert (g.x0_cm, g.y0_cm) == (h.x0_cm, h.y0_cm)
    assert np.array_equal(g.log_odds, h.log_odds)
    assert fast.n_scans == plain.n_scans == 60


def test_hit_map_ignores_a_non_finite_pose():
    hm = HitMap()
    hm.add([np.nan, 0.0, 0.0], [[10.0, 0.0]])
    assert hm.n_scans == 1 and not hm.grid.log_odds.any()


def test_the_stage_returns_a_scan_with_the_new_pose_and_the_same_readings():
    from dataclasses import replace

    from irmap_gui.core.scan import Pose, Scan
    from irmap_gui.pipeline.pose_stage import _with_pose

    scan = Scan(4, 1.25, _scans(1)[0], Pose(1.0, 2.0, 0.5), host_t_s=7.0)
    new = _with_pose(scan, Pose(3.0, 4.0, -0.25))
    plain = replace(scan, pose=Pose(3.0, 4.0, -0.25))
    assert type(new) is Scan and new is not scan
    assert (new.seq, new.t_s, new.host_t_s, new.pose) == (plain.seq, plain.t_s, plain.host_t_s, plain.pose)
    assert np.array_equal(new.ranges_cm, plain.ranges_cm, equal_nan=True) and not new.ranges_cm.flags.writeable
    assert scan.pose == Pose(1.0, 2.0, 0.5)  # the scan passed in is left as it was


def test_points_refuse_a_scan_of_another_sensor():
    import pytest

    tr = tracker.PoseTracker(Mapper(spec=PB9_01), tracker.TrackerSettings())
    tr._angles = tr._angles[:-1]
    tr._frame_key = None
    with pytest.raises(ValueError, match="beams"):
        tr.points(_scans(1)[0])
