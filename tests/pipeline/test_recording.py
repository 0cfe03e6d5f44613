"""Live input without Qt: a link's frames mapped and recorded; recordings found after a crash."""

from __future__ import annotations

import json

import numpy as np

from irmap_gui.core.spec import PB9_01
from irmap_gui.device.protocol import FrameDecoder
from irmap_gui.device.simulator import VirtualRobot
from irmap_gui.device.world import World
from irmap_gui.pipeline import Pipeline
from irmap_gui.store.irlog import read_log
from irmap_gui.store.recorder import Recorder, find_unsaved_recordings
from irmap_gui.store.replay import Replay
from short_logs import straight_map


class FakeLink:
    """A serial link the test feeds by hand, as the reader thread would."""

    made: list = []

    def __init__(self, port, *, on_bytes, on_event, on_frames, scan_period_s, **kw):
        self.port = port
        self.on_bytes, self.on_event, self.on_frames = on_bytes, on_event, on_frames
        self.sent: list[bytes] = []
        self.decoder = FrameDecoder()
        self.closed = False
        FakeLink.made.append(self)

    def send_command(self, line: bytes) -> None:
        self.sent.append(line)

    def receive(self, data: bytes, host_t: float) -> None:
        self.on_bytes(data, host_t)
        self.on_frames(self.decoder.feed(data), host_t)

    def close(self) -> None:
        self.closed = True


def test_a_live_link_is_mapped_recorded_and_browsable_once_it_goes(tmp_path):
    FakeLink.made.clear()
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, link_factory=FakeLink)
    p.set_auto_reconnect(False)
    p.open_port({"kind": "serial", "port": "/dev/ttyFAKE"})
    link = FakeLink.made[-1]
    assert p.mode == "live" and p.recording_path is not None
    assert link.sent == []  # listen first: nothing goes out before a frame of ours
    robot = VirtualRobot(World.load("lecture_room"), seed=3)
    t = 1_700_000_000.0
    link.receive(robot.advance(0.02), t)
    p.pump()
    assert any(b"IDENT" in line for line in link.sent) and any(b"START" in line for line in link.sent)
    while p.n_scans < 40:
        t += 0.02
        link.receive(robot.advance(0.02), t)
        p.pump()
    assert p.n_scans >= 40
    assert wait_mapped(p)
    events = p.take_events()
    assert ("connected", "/dev/ttyFAKE") in events
    assert sum(1 for e in events if e[0] == "scan_received") == p.n_scans
    recording = p.recording_path
    link.on_event({"kind": "disconnected", "reason": "cable pulled"})
    p.pump()
    events = p.take_events()
    assert ("disconnected", "cable pulled", False) in events
    opened = [e[1] for e in events if e[0] == "log_opened"]
    assert opened and opened[0]["live"] and opened[0]["n_scans"] == p.n_scans
    assert p.mode == "replay"
    p.close_port()
    # the recording holds what arrived, and replays to the same map
    assert not recording.with_name(recording.name + ".recording").exists()
    log = read_log(recording)
    assert log.problems == [] and any(r.kind == "TX" for r in log.records)
    n = p.n_scans
    assert Replay(recording).n_scans == n
    p.seek(n)
    assert wait_mapped(p)
    np.testing.assert_array_equal(p.mapper.grid.log_odds, straight_map(recording, n).log_odds)
    p.close()


def wait_mapped(p: Pipeline) -> bool:
    from polling import wait_until

    return wait_until(lambda: p.idle and p.position == p.n_scans, step=p.pump)


def test_unsaved_recordings_are_found_by_their_markers(tmp_path):
    rec = Recorder(tmp_path / "a.irlog", port="/dev/ttyUSB0")
    rec.rx(b"$ODO,0,0,0,0,0,0*0000\r\n", 1.0)
    assert find_unsaved_recordings(tmp_path) == []  # ours, still open
    # a recording of a process that died
    dead = tmp_path / "b.irlog"
    dead.write_bytes(b"#irlog 1 {}\n")
    (tmp_path / "b.irlog.recording").write_text(json.dumps({"pid": 2 ** 22 + 4321, "started": "then"}))
    found = find_unsaved_recordings(tmp_path)
    assert [f["path"] for f in found] == [dead] and found[0]["started"] == "then"
    rec.close()
    assert not (tmp_path / "a.irlog.recording").exists()
    assert (tmp_path / "a.irlog").read_bytes().count(b"\n") == 2


def test_a_port_that_stays_silent_is_given_up_without_a_command(tmp_path):
    from irmap_gui.device.link import LISTEN_S

    now = [1000.0]
    FakeLink.made.clear()
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, link_factory=FakeLink, clock=lambda: now[0])
    p.set_auto_reconnect(False)
    p.open_port({"kind": "serial", "port": "/dev/pts/77"})
    link = FakeLink.made[-1]
    link.receive(b"user@host:~$ " + b"$CMD,START*0000\r\n", 1.0)  # a shell, an echo: not ours
    p.pump()
    p.drive(10.0, 0.0)
    assert link.sent == [] and not link.closed
    now[0] += LISTEN_S + 0.1
    p.pump()
    events = p.take_events()
    errors = [e[1] for e in events if e[0] == "error_occurred"]
    assert any("/dev/pts/77 sent no frame of the irmap protocol" in m for m in errors)
    assert link.closed and link.sent == [] and p.mode != "live"
    p.close()
