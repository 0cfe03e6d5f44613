"""irmap simulate --log: deterministic recordings that replay as live data; clear errors."""

import json
from pathlib import Path

import pytest

from irmap_gui.cli import main
from irmap_gui.core.spec import PB9_01
from irmap_gui.device import protocol
from irmap_gui.store.irlog import read_log
from irmap_gui.store.replay import Replay


def test_path_run_log_is_deterministic_and_replays(tmp_path):
    a, b, c = tmp_path / "a.irlog", tmp_path / "b.irlog", tmp_path / "c.irlog"
    assert main(["simulate", "--log", str(a), "--scans", "40", "--seed", "4", "--quiet"]) == 0
    assert main(["simulate", "--log", str(b), "--scans", "40", "--seed", "4", "--quiet"]) == 0
    assert main(["simulate", "--log", str(c), "--scans", "40", "--seed", "5", "--quiet"]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    log = read_log(a)
    assert log.problems == []
    assert log.meta["world"] == "lecture_room" and log.meta["seed"] == 4
    times = [r.host_t_s for r in log.records]
    assert times == sorted(times)  # host times never go back
    rep = Replay(a)
    assert rep.n_scans == 40 and rep.bad_frames == 0
    s0 = rep.scan(0)
    assert s0.pose is not None and (s0.pose.x_cm, s0.pose.y_cm) == pytest.approx((330.0, -330.0), abs=5.0)
    assert rep.identity is not None and rep.identity.n_beams == 91


def test_calibration_run_log_has_the_station_events(tmp_path):
    path = tmp_path / "cal.irlog"
    rc = main(["simulate", "--world", "calibration_rig", "--log", str(path), "--calibration", "20:40:10",
               "--per-station", "6", "--quiet"])
    assert rc == 0
    log = read_log(path)
    evs = [r.data for r in log.records if r.kind == "EV"]
    names = [e["event"] for e in evs]
    assert names[:2] == ["connected", "calibration_begin"]
    assert names[-2:] == ["calibration_end", "disconnected"]
    assert evs[1]["plan"] == {"stations_cm": [20.0, 30.0, 40.0], "scans_per_station": 6, "beams": "centre"}
    begins = [e for e in evs if e["event"] == "station_begin"]
    assert [(e["index"], e["true_cm"]) for e in begins] == [(0, 20.0), (1, 30.0), (2, 40.0)]
    assert all(e["accepted"] for e in evs if e["event"] == "station_end")
    tx = [r.data for r in log.records if r.kind == "TX"]
    assert tx == [protocol.cmd_plate(200), protocol.cmd_plate(300), protocol.cmd_plate(400)]
    # count the scans between each station's begin and end, and check they see the plate
    dec = protocol.FrameDecoder()
    station, counts, centre = None, {}, {}
    for r in log.records:
        if r.kind == "EV" and r.data["event"] == "station_begin":
            station = r.data["index"]
        elif r.kind == "EV" and r.data["event"] == "station_end":
            station = None
        elif r.kind == "RX":
            for f in dec.feed(r.data):
                if isinstance(f, protocol.ScanFrame) and station is not None:
                    counts[station] = counts.get(station, 0) + 1
                    centre.setdefault(station, []).append(f.ranges_mm[45] / 10.0)
    assert counts == {0: 6, 1: 6, 2: 6}
    means = [sum(v) / len(v) for v in centre.values()]
    assert means[0] < means[1] < means[2]


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--world", "nowhere", "--log", "x.irlog"], "unknown world 'nowhere'"),
    (["simulate", "--log", "x.irlog", "--calibration", "10:300:10"], "has no calibration plate"),
    (["simulate", "--world", "calibration_rig", "--log", "x.irlog", "--calibration", "ten"], "START:STOP:STEP"),
    (["simulate", "--tcp", "0", "--link", "l"], "--link goes with --pty"),
    (["simulate", "--pty", "--speed", "fast"], "--speed"),
    (["simulate", "--pty", "--scans", "3"], "--scans and --calibration go with --log"),
    (["simulate", "--log", "x.irlog", "--scans", "0"], "--scans must be positive"),
])
def test_bad_options_give_one_clear_line(tmp_path, monkeypatch, capsys, argv, needle):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0]


def test_existing_log_is_not_overwritten(tmp_path, capsys):
    path = tmp_path / "run.irlog"
    path.write_text("precious\n")
    assert main(["simulate", "--log", str(path), "--scans", "2", "--quiet"]) == 2
    assert path.read_text() == "precious\n"
    assert "already exists" in capsys.readouterr().err


def test_bad_world_file_is_named(tmp_path, capsys):
    world = tmp_path / "w.json"
    world.write_text(json.dumps({"format": "irmap-world", "version": 1, "walls": [{"points": [[0, 0]]}]}))
    assert main(["simulate", "--world", str(world), "--log", str(tmp_path / "x.irlog")]) == 2
    err = capsys.readouterr().err
    assert str(world) in err and "walls[0].points" in err


@pytest.mark.slow
def test_committed_paper_run_is_what_the_simulator_makes_now(tmp_path):
    """sample_logs/ must be regenerable: `python tools/make_sample_logs.py` rebuilds it."""
    import numpy as np

    from irmap_gui.pipeline.offline import load_scans
    from irmap_gui.commands.simulate import record_path_run
    from irmap_gui.device.world import GroundTruth, World, ground_truth

    sample = Path(__file__).resolve().parents[2] / "sample_logs"
    world = World.load("lecture_room")
    fresh = tmp_path / "lecture_room.irlog"
    record_path_run(fresh, world, 635, seed=1)
    assert fresh.read_bytes() == (sample / "lecture_room.irlog").read_bytes(), \
        "sample_logs/lecture_room.irlog is stale: run python tools/make_sample_logs.py"
    committed = GroundTruth.load(sample / "lecture_room.truth.npz")
    poses = [s.pose for s in load_scans(fresh, PB9_01)[0]]
    now = ground_truth(world, poses, *committed.shape, committed.cell_cm, committed.x0_cm, committed.y0_cm)
    for name in ("occupied", "observable", "visible", "free"):
        assert np.array_equal(getattr(now, name), getattr(committed, name)), name


def test_odometry_noise_changes_odometry_only(tmp_path):
    exact, noisy = tmp_path / "exact.irlog", tmp_path / "noisy.irlog"
    assert main(["simulate", "--log", str(exact), "--scans", "30", "--quiet"]) == 0
    assert main(["simulate", "--log", str(noisy), "--scans", "30", "--odometry-noise", "0.05", "--quiet"]) == 0

    def frames(path):
        dec = protocol.FrameDecoder()
        out = []
        for r in read_log(path).records:
            if r.kind == "RX":
                out += dec.feed(r.data)
        return out

    a, b = frames(exact), frames(noisy)
    scans_a = [f for f in a if isinstance(f, protocol.ScanFrame)]
    scans_b = [f for f in b if isinstance(f, protocol.ScanFrame)]
    # the robot drives the same way and the scanner sees the same: only the encoders err
    assert scans_a == scans_b and len(scans_a) == 30
    odo_a = [f for f in a if isinstance(f, protocol.OdometryFrame)]
    odo_b = [f for f in b if isinstance(f, protocol.OdometryFrame)]
    assert len(odo_a) == len(odo_b) and odo_a != odo_b
    assert main(["simulate", "--log", str(tmp_path / "x.irlog"), "--odometry-noise", "2"]) == 2
