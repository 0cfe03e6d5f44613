"""A recorded virtual-URG run (simulate -> record --scip -> replay/evaluate) opens like any log."""

import json
import os
import subprocess
import sys

import pytest

from irmap_gui.core.spec import PB9_01
from irmap_gui.device.scip_link import ScipLink
from irmap_gui.device.virtual_urg import start_pty
from tests.polling import wait_until


def _cli(*argv, timeout=300):
    out = subprocess.run([sys.executable, "-m", "irmap_gui.cli", *argv], capture_output=True,
                         env=dict(os.environ), timeout=timeout)
    assert out.returncode == 0, out.stderr.decode(errors="replace")
    return out.stdout


def _record_with_odometry(tmp_path, scans: int):
    # speed 1: the scans' host times come from the scanner's clock (TM), the
    # odometry's from their arrival; a faster virtual clock would pair them wrongly
    sim = subprocess.Popen(
        [sys.executable, "-m", "irmap_gui.cli", "simulate", "--sensor", "urg-04lx", "--pty",
         "--link", str(tmp_path / "urg"), "--odom-link", str(tmp_path / "odo"), "--speed", "1",
         "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=dict(os.environ))
    try:
        assert sim.stdout.readline().startswith(b"/dev/"), sim.stderr.read()
        assert sim.stdout.readline().startswith(b"/dev/"), sim.stderr.read()
        log = tmp_path / "run.irlog"
        _cli("record", "--scip", str(tmp_path / "urg"), "--odom-port", str(tmp_path / "odo"),
             "-o", str(log), "--scans", str(scans), "--quiet")
    finally:
        sim.terminate()
        sim.wait(10)
    return log


@pytest.mark.slow
def test_recorded_urg_run_with_odometry_maps_the_lecture_room(tmp_path):
    log = _record_with_odometry(tmp_path, 200)
    rep = json.loads(_cli("replay", str(log), "--json", "--quiet"))
    assert rep["format"] == "scip2" and rep["sensor"]["name"] == "urg-04lx"
    assert rep["pose"] == "odometry" and rep["scans"] >= 200
    assert rep["scans_without_pose"] <= 5
    ev = json.loads(_cli("evaluate", str(log), "--world", "lecture_room", "--correction", "raw",
                         "--json", "--quiet"))
    (res,) = ev["results"]
    assert res["settings"]["r_max_cm"] == 560.0       # the profile's R_max
    assert res["f1"] > 0.8, res
    # matched: the first scan at its own odometry pose, not the world's start
    ev = json.loads(_cli("evaluate", str(log), "--world", "lecture_room", "--pose", "match",
                         "--json", "--quiet"))
    (res,) = ev["results"]
    assert res["correction"] == "raw" and res["f1"] > 0.75, res   # 0.50 when it started at the world's start
    # convert writes its 682 beams as $SCANP parts; the .irlog replays with the URG's profile
    _cli("convert", str(log), "-o", str(tmp_path / "conv.irlog"), "--quiet")
    conv = json.loads(_cli("replay", str(tmp_path / "conv.irlog"), "--json", "--quiet"))
    assert conv["format"] == "irlog" and conv["sensor"]["name"] == "urg-04lx"
    assert conv["scans"] == rep["scans"] and not conv["device_problems"] and conv["bad_frames"] == 0
    assert conv["correction"] == "raw" and conv["r_max_cm"] == 560.0


def test_scip_log_without_odometry_opens_and_its_pose_is_matched(tmp_path):
    from irmap_gui.core.mapper import MapperSettings
    from irmap_gui.pipeline.pose_stage import PoseStage
    from irmap_gui.pipeline.sources import open_log_source
    from irmap_gui.store.recorder import Recorder

    log = tmp_path / "urg.irlog"
    runner = start_pty("lecture_room", seed=1, speed=None)
    rec = Recorder(log, meta={"protocol": "scip2"}, marker=False)
    got = []
    try:
        link = ScipLink(runner.path, on_bytes=rec.rx, on_sent=rec.tx, on_event=rec.link_event,
                        on_scans=lambda scans, t: got.extend(scans))
        assert wait_until(lambda: len(got) >= 20, 30.0)
        link.close()
    finally:
        runner.stop()
        rec.close()
    src = open_log_source(log, PB9_01)
    assert src.format == "scip2" and src.spec.name == "urg-04lx" and len(src) >= 20
    assert all(s.pose is None for s in src.iter_scans())
    assert src.summary()["scans_without_pose"] == len(src)
    from irmap_gui.pipeline.offline import has_odometry

    assert not has_odometry(list(src.iter_scans()))
    stage = PoseStage(MapperSettings(pose="auto"), src.spec, has_odometry=False)
    assert stage.resolved_pose == "match"
