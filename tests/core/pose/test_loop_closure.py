"""Loop closure on a simulated loop: revisits found by submap matching, APE reduced."""

import math

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper
from irmap_gui.core.pose import loop_closure, tracker
from irmap_gui.core.spec import PB9_01
from irmap_gui.device.world import World

from . import _sim

pytest.importorskip("gtsam")

#: a room with a block in the middle, driven round once and a bit further
LOOP = {"format": "irmap-world", "version": 1, "name": "loop",
        "walls": [{"points": [[0, 0], [700, 0], [700, -500], [0, -500]], "closed": True},
                  {"points": [[200, -180], [500, -180], [500, -320], [200, -320]], "closed": True}],
        "start_pose": {"x_cm": 100.0, "y_cm": -90.0, "theta_deg": 0.0},
        "path": {"speed_cm_s": 20.0, "waypoints": [[600, -90], [600, -410], [100, -410], [100, -90], [400, -90]]}}


def _ape(P, T):
    return float(np.sqrt(np.mean(np.sum((P[:, :2] - T[:, :2]) ** 2, axis=1))))


@pytest.fixture(scope="module")
def loop_run():
    poses, ranges, _ = _sim.run(World.from_dict(LOOP), 2000)
    tr = tracker.PoseTracker(Mapper(spec=PB9_01))
    return poses, [tr.points(r) for r in ranges]


def test_revisits_are_found_and_the_graph_brings_the_run_back(loop_run):
    truth, points = loop_run
    odo = _sim.drifting_odometry(truth, 0.01, 0.5)
    before = _ape(odo, truth)
    opt, closures = loop_closure.close_loops(odo, points)
    assert closures, "no loop closure found"
    travel = loop_closure.path_length_cm(truth)
    for e in closures:
        assert e.kind == "loop" and e.i < e.j
        assert travel[e.j] - travel[e.i] > 500.0
        # each closure measures the true relative pose to within a few cm and a degree
        true_rel = loop_closure.se2.between(truth[e.i], truth[e.j])
        assert math.hypot(*(e.measurement[:2] - true_rel[:2])) < 6.0
        assert abs(math.degrees(loop_closure.se2.wrap(e.measurement[2] - true_rel[2]))) < 1.0
    after = _ape(opt, truth)
    assert before > 15.0
    assert after < 0.5 * before


def test_no_revisit_no_closure(loop_run):
    truth, points = loop_run
    n = len(truth) // 3  # a third of the loop: never back where it was
    opt, closures = loop_closure.close_loops(truth[:n], points[:n])
    assert closures == []
    assert np.array_equal(opt, truth[:n])


def test_settings_are_checked():
    with pytest.raises(ValueError, match="keyframe_every"):
        loop_closure.LoopClosureSettings(keyframe_every=0).validate()
    with pytest.raises(ValueError, match="4 poses for 3 scans"):
        loop_closure.find_loop_closures(np.zeros((4, 3)), [np.zeros((0, 2))] * 3)
