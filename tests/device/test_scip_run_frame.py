"""Where a URG run's map lies: the frame of its first scan.

A recorded URG run mapped with scan matching scored far below the same run
mapped with odometry (F1 0.46 against 0.998, with match scores of 0.88): the
matches were right, the map's frame was not. Two causes, each tested here:
the pose stage put the first scan at the given start pose even when the scan
had an odometry pose of its own, and the virtual URG's robot drove off at
power-on, so a run recorded later did not begin at the world's start pose
(the frame a run without odometry is scored in).
"""

from dataclasses import replace

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.scan import Pose, Scan
from irmap_gui.device import scip
from irmap_gui.device.virtual_urg import VirtualUrg
from irmap_gui.device.world import World
from irmap_gui.pipeline.offline import map_scans, score_map
from irmap_gui.pipeline.pose_stage import PoseStage

WORLD = "lecture_room"


def _urg_scans(urg: VirtualUrg, n: int) -> list[Scan]:
    """``n`` scans streamed by ``urg`` (``MD``), with the robot's odometry at each."""
    la = urg.layout
    dec = scip.ScipDecoder()
    urg.handle(scip.cmd_md(la.amin, la.amax))
    out = []
    while len(out) < n:
        data = urg.advance(la.scan_period_s)
        for r in dec.feed(data):
            if r.is_scan and r.status == "99":
                o = urg.robot.odometry_pose
                out.append(Scan(len(out), r.timestamp / 1000.0, la.ranges_cm(r.values),
                                Pose(o.x_cm, o.y_cm, o.theta_rad)))
    return out


def test_virtual_urg_robot_sets_off_with_the_first_scan_asked_for():
    urg = VirtualUrg(WORLD, seed=1)
    start = urg.world.start_pose
    urg.advance(3.0)  # powered on, nobody measuring yet: the robot waits
    assert (urg.robot.pose.x_cm, urg.robot.pose.y_cm) == pytest.approx((start.x_cm, start.y_cm))
    scans = _urg_scans(urg, 20)
    first = urg.sent[-20][1]
    assert (first.x_cm, first.y_cm) == pytest.approx((start.x_cm, start.y_cm), abs=2.0)
    assert scans[-1].pose.x_cm > start.x_cm + 20.0  # and then drives its path


def test_first_scan_with_odometry_keeps_its_pose_under_a_start_pose():
    urg = VirtualUrg(WORLD, seed=1)
    (scan,) = _urg_scans(urg, 1)
    scan = replace(scan, pose=Pose(400.0, -330.0, 0.25))
    mapper = Mapper(MapperSettings(correction="raw", r_max_cm=560.0, pose="match"), spec=urg.spec)
    stage = PoseStage(mapper.settings, urg.spec, has_odometry=True, start_pose=(330.0, -330.0, 0.0))
    out, _ = stage.correct(scan, mapper)
    assert (out.pose.x_cm, out.pose.y_cm, out.pose.theta_rad) == pytest.approx((400.0, -330.0, 0.25))
    # without odometry the start pose is the first scan's
    stage = PoseStage(mapper.settings, urg.spec, has_odometry=False, start_pose=(330.0, -330.0, 0.0))
    out, _ = stage.correct(replace(scan, pose=None), mapper)
    assert (out.pose.x_cm, out.pose.y_cm, out.pose.theta_rad) == pytest.approx((330.0, -330.0, 0.0))


@pytest.mark.slow
def test_urg_run_started_late_maps_with_matching_as_with_odometry():
    urg = VirtualUrg(WORLD, seed=1)
    urg.advance(4.0)  # the host connects a while after power-on
    scans = _urg_scans(urg, 120)
    world = World.load(WORLD)
    sp = world.start_pose
    odo = [s.pose for s in scans]
    f1 = {}
    for label, run_scans in (("odometry", scans), ("match", scans),
                             ("none", [replace(s, pose=None) for s in scans])):
        pose = "odometry" if label == "odometry" else "match"
        m = Mapper(MapperSettings(correction="raw", r_max_cm=560.0, pose=pose), spec=urg.spec)
        # as `irmap evaluate` does without true poses: the world's start for a scan without odometry
        map_scans(m, run_scans, start_pose=(sp.x_cm, sp.y_cm, sp.theta_rad))
        f1[label] = score_map(m.grid, world, odo, urg.spec)["f1"]
    assert f1["odometry"] > 0.95, f1
    assert f1["match"] > 0.85 and f1["none"] > 0.9, f1
    assert np.isfinite(list(f1.values())).all()
