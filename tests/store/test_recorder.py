"""The one recorder: line splitting, commands and events, the crash-recovery marker."""

import json
import os

import pytest

from irmap_gui.device.link import LinkEvent
from irmap_gui.store.irlog import read_log
from irmap_gui.store.recorder import (
    Recorder,
    default_recordings_dir,
    find_unsaved_recordings,
    forget_recording_marker,
    new_recording_path,
)


def _records(path):
    return [(r.host_t_s, r.kind, r.data) for r in read_log(path).records]


def test_received_bytes_are_split_after_each_line_end_and_partial_lines_kept(tmp_path):
    path = tmp_path / "b.irlog"
    rec = Recorder(path, max_pending=64, marker=False)
    rec.rx(b"$A*0000\r\n$B", 1.0)
    rec.rx(b"*1111\r", 2.0)
    rec.rx(b"\n\n$C", 3.0)
    rec.rx(b"x" * 100, 4.0)  # over max_pending without '\n': written in a piece
    rec.rx(b"tail", 4.5)
    assert rec.lines == 3
    rec.end_of_reception(6.0)  # disconnect: the partial line is kept
    rec.close()
    cx = b"$C" + b"x" * 100
    assert [(t, d) for t, _, d in _records(path)] == [
        (1.0, b"$A*0000\r\n"), (3.0, b"$B*1111\r\n"), (3.0, b"\n"),
        (4.0, cx[:64]), (6.0, cx[64:] + b"tail")]


def test_two_ports_sharing_a_log_each_keep_their_own_partial_line(tmp_path):
    """A URG's scanner port and the robot's odometry port in one log: no line glued to another's half."""
    path = tmp_path / "two.irlog"
    rec = Recorder(path, marker=False)
    rec.rx(b"MD0044", 1.0, stream="scanner")          # half a SCIP line...
    rec.rx(b"$ODO,1,2,3*00\r\n$OD", 1.1, stream="odometry")  # ...a whole frame and half of one
    rec.rx(b"07250100\n99b\n", 1.2, stream="scanner")
    rec.rx(b"O,4*11\r\n", 1.3, stream="odometry")
    rec.rx(b"0Ee", 1.4, stream="scanner")
    rec.end_of_reception(1.5, stream="odometry")      # nothing pending there: nothing written
    assert rec.lines == 4
    rec.close()                                      # the scanner's partial line is kept
    got = [(t, d) for t, _, d in _records(path)]
    assert got[:-1] == [(1.1, b"$ODO,1,2,3*00\r\n"), (1.2, b"MD004407250100\n"), (1.2, b"99b\n"),
                        (1.3, b"$ODO,4*11\r\n")]
    assert got[-1][1] == b"0Ee" and got[-1][0] >= 1.4


def test_no_record_exceeds_the_bound_and_every_byte_is_kept(tmp_path):
    path = tmp_path / "big.irlog"
    rec = Recorder(path, max_pending=100, marker=False)
    blob = bytes(range(256)) * 40 + b"\n" + b"y" * 250 + b"\n" + b"partial"
    rec.rx(blob, 1.0)
    rec.close()  # closing writes the partial line too
    records = read_log(path).records
    assert all(len(r.data) <= 100 for r in records)
    assert b"".join(r.data for r in records) == blob


def test_commands_events_and_header_in_the_order_they_happened(tmp_path):
    path = tmp_path / "c.irlog"
    with Recorder(path, port="/dev/ttyUSB0", marker=False) as rec:
        rec.event("connected", 1.0, port="/dev/ttyUSB0", baud=115200)
        rec.tx(b"$CMD,START*0000\r\n", 1.5)
        rec.rx(b"$ACK,START,1*0000\r\n", 2.0)
        rec.event("station_begin", 2.5, index=0, true_cm=10.0)
        assert rec.records == 4 and not rec.closed
    assert rec.closed
    rec.rx(b"late\n", 9.0)  # after close: ignored, not an error
    rec.event("late", 9.0)
    log = read_log(path)
    assert log.meta["port"] == "/dev/ttyUSB0" and log.meta["app"] == "irmap-gui"
    assert _records(path) == [
        (1.0, "EV", {"event": "connected", "port": "/dev/ttyUSB0", "baud": 115200}),
        (1.5, "TX", b"$CMD,START*0000\r\n"),
        (2.0, "RX", b"$ACK,START,1*0000\r\n"),
        (2.5, "EV", {"event": "station_begin", "index": 0, "true_cm": 10.0}),
    ]


def test_given_metadata_replaces_the_default_header(tmp_path):
    path = tmp_path / "m.irlog"
    Recorder(path, meta={"created_utc": "2026-01-01T00:00:00Z", "world": "w"}, marker=False).close()
    assert path.read_bytes() == b'#irlog 1 {"created_utc": "2026-01-01T00:00:00Z", "world": "w"}\n'


def test_link_events_are_recorded_as_the_log_format_wants(tmp_path):
    path = tmp_path / "l.irlog"
    rec = Recorder(path, marker=False)
    rec.link_event(LinkEvent("connected", 1.0, "loop://"), baud=9600)
    rec.rx(b"$ODO,1*00", 2.0)  # the cable goes mid-line
    rec.link_event(LinkEvent("silent", 2.5, "loop://", "no frames"))  # not a recording's business
    rec.link_event(LinkEvent("disconnected", 3.0, "loop://", "cable pulled"))
    rec.close()
    assert _records(path) == [
        (1.0, "EV", {"event": "connected", "port": "loop://", "baud": 9600}),
        (3.0, "RX", b"$ODO,1*00"),
        (3.0, "EV", {"event": "disconnected", "reason": "cable pulled"}),
    ]


def test_an_existing_log_is_refused_and_no_marker_is_left(tmp_path):
    path = tmp_path / "x.irlog"
    path.write_bytes(b"keep me")
    with pytest.raises(FileExistsError, match="already exists"):
        Recorder(path)
    assert path.read_bytes() == b"keep me"
    assert not (tmp_path / "x.irlog.recording").exists()
    Recorder(path, overwrite=True, marker=False).close()
    assert path.read_bytes().startswith(b"#irlog 1 ")


def test_the_marker_says_a_recording_is_open_until_it_is_closed(tmp_path):
    rec = Recorder(tmp_path / "sub" / "a.irlog", port="/dev/ttyUSB0")  # the folder is made
    marker = tmp_path / "sub" / "a.irlog.recording"
    info = json.loads(marker.read_text(encoding="utf-8"))
    assert info["pid"] == os.getpid() and info["port"] == "/dev/ttyUSB0" and info["started"]
    rec.rx(b"$ODO,0,0,0,0,0,0*0000\r\n", 1.0)
    assert find_unsaved_recordings(tmp_path / "sub") == []  # ours, still open
    rec.close()
    rec.close()  # twice is fine
    assert not marker.exists()
    assert (tmp_path / "sub" / "a.irlog").read_bytes().count(b"\n") == 2
    assert not (tmp_path / "b.irlog.recording").exists()
    Recorder(tmp_path / "b.irlog", marker=False).close()
    assert not (tmp_path / "b.irlog.recording").exists()


def test_recordings_of_a_process_that_died_are_found_and_forgotten(tmp_path):
    dead = tmp_path / "b.irlog"
    dead.write_bytes(b"#irlog 1 {}\n")
    (tmp_path / "b.irlog.recording").write_text(
        json.dumps({"pid": 2 ** 22 + 4321, "started": "then", "port": "COM3"}))
    # a marker whose log is gone is cleaned up; a live process's recording is left alone
    (tmp_path / "gone.irlog.recording").write_text(json.dumps({"pid": 2 ** 22 + 4322}))
    (tmp_path / "busy.irlog").write_bytes(b"#irlog 1 {}\n")
    (tmp_path / "busy.irlog.recording").write_text(json.dumps({"pid": os.getppid()}))
    (found,) = find_unsaved_recordings(tmp_path)
    assert found["path"] == dead and found["started"] == "then" and found["port"] == "COM3"
    assert found["size"] == dead.stat().st_size
    assert not (tmp_path / "gone.irlog.recording").exists()
    forget_recording_marker(found)
    assert find_unsaved_recordings(tmp_path) == [] and dead.exists()
    assert find_unsaved_recordings(tmp_path / "missing") == []


def test_new_recording_paths_never_reuse_a_log_or_a_marker(tmp_path):
    first = new_recording_path(tmp_path)
    assert first.parent == tmp_path and first.name.startswith("irmap-") and first.suffix == ".irlog"
    first.with_name(first.name + ".recording").write_text("{}")
    second = new_recording_path(tmp_path)
    assert second != first and not second.exists()


def test_the_recordings_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("IRMAP_RECORDINGS_DIR", str(tmp_path / "here"))
    assert default_recordings_dir() == tmp_path / "here"
    monkeypatch.delenv("IRMAP_RECORDINGS_DIR")
    monkeypatch.setenv("IRMAP_NO_USER_SETTINGS", "1")
    assert default_recordings_dir().name == f"irmap-recordings-{os.getpid()}"
    monkeypatch.delenv("IRMAP_NO_USER_SETTINGS")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    monkeypatch.setattr("sys.platform", "linux")
    assert default_recordings_dir() == tmp_path / "data" / "irmap" / "irmap-gui" / "recordings"
