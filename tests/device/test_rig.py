"""The virtual calibration rig without Qt: scans through the assembler, everything recorded."""

import queue

import numpy as np

from irmap_gui.core.spec import PB9_01
from irmap_gui.device.rig import VirtualRig
from irmap_gui.store.irlog import read_log
from irmap_gui.store.recorder import Recorder
from irmap_gui.store.replay import Replay

TIMEOUT_S = 30.0


def _rig(path, **kw):
    got = queue.Queue()
    rig = VirtualRig(path, lambda p: Recorder(p, meta={"world": "calibration_rig"}, marker=False),
                     on_scan=lambda scan, take: got.put(("scan", scan, take)),
                     on_plate=lambda cm: got.put(("plate", cm)),
                     on_failed=lambda text: got.put(("failed", text)), seed=4,
                     **{"spec": PB9_01, **kw})
    return rig, got


def _take(got, kind):
    item = got.get(timeout=TIMEOUT_S)
    assert item[0] == kind, item
    return item


def test_the_rig_hands_out_the_scans_its_recording_gives_back(tmp_path):
    path = tmp_path / "rig.irlog"
    rig, got = _rig(path)
    rig.begin({"stations_cm": [50.0, 120.0], "scans_per_station": 5, "beams": "centre"})
    scans = {}
    for index, true_cm in enumerate((50.0, 120.0)):
        rig.place_plate(true_cm)
        assert _take(got, "plate")[1] == true_cm
        take = rig.station_begin(index, true_cm, 5)
        scans[take] = [_take(got, "scan")[1:] for _ in range(5)]
        assert all(t == take for _, t in scans[take])
        rig.station_end(index, True)
    rig.end()
    rig.close()
    assert rig.wait(TIMEOUT_S)
    assert got.empty()  # exactly the scans asked for, and no failure
    centre = [np.median([s.ranges_cm[45] for s, _ in scans[k]]) for k in (1, 2)]
    assert abs(centre[0] - 50.0) < 10.0 and abs(centre[1] - 120.0) < 20.0
    # the scans come from the assembler: paired with the odometry's pose
    assert all(s.pose is not None for k in scans for s, _ in scans[k])

    log = read_log(path)
    assert not log.problems and log.meta["world"] == "calibration_rig"
    names = [r.data["event"] for r in log.records if r.kind == "EV"]
    assert names == ["calibration_begin", "station_begin", "station_end",
                     "station_begin", "station_end", "calibration_end"]
    tx = b"".join(r.data for r in log.records if r.kind == "TX")
    assert b"$CMD,PLATE,500" in tx and b"$CMD,PLATE,1200" in tx and b"$CMD,RATE,20" in tx
    # replaying the recording through the live path gives the very same scans per station
    replay = Replay(path)
    begins = [e for e in replay.events if e.name in ("station_begin", "station_end")]
    for k, (b, e) in enumerate(zip(begins[0::2], begins[1::2]), start=1):
        logged = list(replay.iter_scans(b.scans_before, e.scans_before))
        assert [s.seq for s in logged] == [s.seq for s, _ in scans[k]]
        for a, (c, _) in zip(logged, scans[k]):
            np.testing.assert_array_equal(a.ranges_cm, c.ranges_cm)
            assert a.pose == c.pose


def test_an_ended_take_stops_streaming_and_queued_events_survive_close(tmp_path):
    path = tmp_path / "cut.irlog"
    rig, got = _rig(path, time_factor=4.0)  # paced, so the take is still running when it ends
    rig.begin({"stations_cm": [80.0], "scans_per_station": 500, "beams": "centre"})
    rig.place_plate(80.0)
    _take(got, "plate")
    take = rig.station_begin(0, 80.0, 500)
    assert _take(got, "scan")[2] == take
    rig.station_end(0, False)
    rig.note("cancelled by the user")
    rig.end()
    rig.close()
    assert rig.wait(TIMEOUT_S)
    events = [r.data for r in read_log(path).records if r.kind == "EV"]
    assert events[-3:] == [{"event": "station_end", "index": 0, "accepted": False},
                           {"event": "note", "text": "cancelled by the user"},
                           {"event": "calibration_end"}]


def test_a_recording_that_cannot_be_made_is_reported(tmp_path):
    (tmp_path / "taken.irlog").write_bytes(b"not mine")
    rig, got = _rig(tmp_path / "taken.irlog")
    rig.begin({})
    text = _take(got, "failed")[1]
    assert "cannot create the calibration recording" in text and "taken.irlog" in text
    assert rig.wait(TIMEOUT_S)
    assert (tmp_path / "taken.irlog").read_bytes() == b"not mine"
