"""SCIP 2.0 end to end through real pseudo-terminals: virtual URG -> ScipLink -> scans."""

import json
import os
import subprocess
import sys
import threading

import numpy as np
import pytest

from irmap_gui.device import scip
from irmap_gui.device.combine import ScanOdometryCombiner, WholeLines
from irmap_gui.device.link import SerialLink
from irmap_gui.device.protocol import OdometryFrame
from irmap_gui.device.scip_link import ScipLink
from irmap_gui.device.virtual_port import PtyRunner
from irmap_gui.device.virtual_urg import VirtualUrg, start_pty

WAIT_S = 20.0


class _Collect:
    def __init__(self, n):
        self.n = n
        self.scans = []
        self.events = []
        self.enough = threading.Event()
        self.gone = threading.Event()

    def on_scans(self, scans, host_t):
        self.scans.extend(scans)
        if len(self.scans) >= self.n:
            self.enough.set()

    def on_event(self, ev):
        self.events.append(ev)
        if ev.kind == "disconnected":
            self.gone.set()


def _check_against_truth(urg: VirtualUrg, scans):
    """Every decoded scan is the ray-cast one within the URG's noise (and mm rounding)."""
    truth = {ts: true for ts, _, true in list(urg.sent)}
    layout = urg.layout
    checked = 0
    for s in scans:
        ts = int(round(s.t_s * 1000)) % scip.TIMESTAMP_WRAP
        if ts not in truth:
            continue  # older than what the device keeps
        true = truth[ts]
        ok = np.isfinite(true) & (true * 10 >= layout.dmin_mm + 20) & (true * 10 <= layout.dmax_mm - 60)
        r = s.ranges_cm
        assert np.isfinite(r[ok]).all()
        bound = np.where(true[ok] <= 100.0, 1.0, 0.01 * true[ok]) + 0.05
        assert (np.abs(r[ok] - true[ok]) <= bound).all()
        assert np.isnan(r[~np.isfinite(true)]).all()   # no return stays no return
        checked += 1
    assert checked >= 3


def test_virtual_urg_answers_and_streams():
    runner = start_pty("lecture_room", seed=3)
    c = _Collect(8)
    try:
        link = ScipLink(runner.path, on_scans=c.on_scans, on_event=c.on_event)
        assert c.enough.wait(WAIT_S), c.events
        assert link.ready
        assert link.version["PROT"] == "SCIP 2.0"
        assert link.session.parameters["DMAX"] == "5600"
        assert link.session.state["STAT"] == "Sensor works well."
        assert link.layout == scip.URG_04LX
        assert link.clock.offset_s is not None
        assert link.spec.n_beams == 682
        s = c.scans[-1]
        assert s.pose is None and s.ranges_cm.shape == (682,)
        assert np.diff([x.t_s for x in c.scans]) == pytest.approx(0.1)
        link.close()
        _check_against_truth(runner.urg, c.scans)
        assert link.decoder.stats.bad_replies == 0, link.decoder.stats.as_dict()
        assert not [e for e in c.events if e.kind == "error"], c.events
    finally:
        runner.stop()


class _Faulty:
    """A virtual URG whose line has faults: garbage between replies, a reply cut in two."""

    def __init__(self, urg):
        self.urg = urg
        self.faults = 0
        #: counts (1-based, in the order sent) of the scans the cut took
        self.lost: set = set()

    def handle(self, data):
        self.urg.handle(data)

    def advance(self, dt):
        # under load one call may emit several scans: the faults go by the scans' own count
        before = self.urg.scans_sent
        out = self.urg.advance(dt)
        after = self.urg.scans_sent
        if before < 4 <= after:
            self.faults += 1
            out = b"\x00\xff#noise\r\n" + out + b"more noise"
        if before < 8 <= after:
            self.faults += 1
            k = -1
            for _ in range(8 - before):  # the 8th scan's reply is the (8 - before)-th in this output
                k = out.index(b"99b", k + 1)
            out = out[: k + 300]  # the cable is cut mid-reply; the next one starts clean
            self.lost.update(range(8, after + 1))  # the 8th and any sent after it in the same output
        return out


def test_garbage_and_a_cut_resynchronise():
    urg = VirtualUrg("lecture_room", seed=1)
    faulty = _Faulty(urg)
    runner = PtyRunner(faulty, speed=1.0).start()
    c = _Collect(11)
    try:
        link = ScipLink(runner.path, on_scans=c.on_scans, on_event=c.on_event)
        assert c.enough.wait(WAIT_S), (c.events, link.decoder.stats.as_dict())
        link.close()
        st = link.decoder.stats
        assert faulty.faults == 2
        assert st.rejected["cut"] == 1 and st.rejected["garbage"] >= 1, st.as_dict()
        # the scans around the faults are all there but the one cut (by the order they were sent: under
        # load the virtual clock does not tick in whole scan periods)
        got = {int(round(s.t_s * 1000)) % scip.TIMESTAMP_WRAP for s in c.scans}
        sent = [ts for ts, _, _ in urg.sent]
        assert 8 in faulty.lost and sent[7] not in got, (sent, sorted(got))
        assert {sent[i - 1] for i in (3, 4, 5, 6, 7, 9, 10, 11) if i not in faulty.lost} <= got, (sent, sorted(got))
        _check_against_truth(urg, c.scans)
    finally:
        runner.stop()


def test_unplug_gives_one_disconnect():
    runner = start_pty("lecture_room")
    c = _Collect(2)
    link = ScipLink(runner.path, on_scans=c.on_scans, on_event=c.on_event)
    try:
        assert c.enough.wait(WAIT_S)
        runner.stop()                      # the pty goes away: a pulled cable
        assert c.gone.wait(WAIT_S)
        assert not link.is_open
        link.close()                       # closing again tells nothing more
        assert [e.kind for e in c.events].count("disconnected") == 1, c.events
        assert "disconnected" in link.disconnect_reason
    finally:
        link.close()
        runner.stop()


def test_scip11_device_is_switched():
    runner = start_pty("lecture_room", scip1=True)
    c = _Collect(3)
    try:
        link = ScipLink(runner.path, on_scans=c.on_scans, on_event=c.on_event)
        assert c.enough.wait(WAIT_S), c.events
        assert runner.urg.scip2 and link.ready
        link.close()
        assert not [e for e in c.events if e.kind == "error"], c.events
    finally:
        runner.stop()


def test_scip11_device_without_the_switch_is_reported():
    runner = start_pty("lecture_room", scip1=True)
    c = _Collect(1)
    errors = threading.Event()

    def on_event(ev):
        c.on_event(ev)
        if ev.kind == "error" and "SCIP 1.1" in ev.reason:
            errors.set()
    try:
        link = ScipLink(runner.path, on_scans=c.on_scans, on_event=on_event,
                        switch_scip1=False, align_clock=False)
        assert errors.wait(WAIT_S), c.events
        assert not runner.urg.scip2 and not link.ready
        link.close()
    finally:
        runner.stop()


def test_time_stamp_wrap_keeps_device_time_continuous():
    runner = start_pty("lecture_room", clock_start_ms=scip.TIMESTAMP_WRAP - 250)
    c = _Collect(8)
    try:
        link = ScipLink(runner.path, on_scans=c.on_scans, on_event=c.on_event)
        assert c.enough.wait(WAIT_S)
        link.close()
        t = np.array([s.t_s for s in c.scans])
        assert (np.diff(t) > 0).all() and t[-1] * 1000 > scip.TIMESTAMP_WRAP
    finally:
        runner.stop()


def test_scanner_and_odometry_ports_combine_by_time():
    runner = start_pty("lecture_room", odometry=True)
    comb = ScanOdometryCombiner()
    lock = threading.Lock()
    done = threading.Event()
    out = []
    odo_dec = []

    def on_scans(scans, host_t):
        with lock:
            for s in scans:
                comb.push_scan(s)
            out.extend(comb.pop_ready(host_t))
            if sum(1 for s in out if s.pose is not None) >= 8:
                done.set()

    def on_frames(frames, host_t):
        with lock:
            for f in frames:
                if isinstance(f, OdometryFrame):
                    comb.push_odometry(f, host_t)
                    odo_dec.append(f)
            out.extend(comb.pop_ready(host_t))

    odo = SerialLink(runner.odom_path, on_frames=on_frames)
    link = ScipLink(runner.path, on_scans=on_scans)
    try:
        assert done.wait(WAIT_S), (len(out), len(odo_dec))
    finally:
        link.close()
        odo.close()
        runner.stop()
    truth = {ts: pose for ts, pose, _ in list(runner.urg.sent)}
    for s in out:
        if s.pose is None:
            continue
        p = truth.get(int(round(s.t_s * 1000)))
        if p is not None:
            # host-time pairing over two ptys: within a few cm of the true pose (50 Hz odometry)
            assert abs(s.pose.x_cm - p.x_cm) < 5 and abs(s.pose.y_cm - p.y_cm) < 5


def test_whole_lines_keep_streams_apart():
    got = []
    a, b = WholeLines(lambda d, t: got.append(d)), WholeLines(lambda d, t: got.append(d))
    a.feed(b"MD00", 1.0)
    b.feed(b"$ODO,1*", 1.0)
    a.feed(b"44\n99b\n", 1.1)
    b.feed(b"FFFF\r\n", 1.2)
    assert got == [b"MD0044\n99b\n", b"$ODO,1*FFFF\r\n"]
    a.feed(b"cut", 2.0)
    assert a.flush(2.1) == b"cut" and got[-1] == b"cut"


def test_cli_simulate_record_and_load(tmp_path):
    from irmap_gui.store.readers.scip_log import is_scip_log, load_scip_log
    from irmap_gui.store.irlog import read_log

    env = dict(os.environ)
    sim = subprocess.Popen(
        [sys.executable, "-m", "irmap_gui.cli", "simulate", "--sensor", "urg-04lx", "--pty",
         "--link", str(tmp_path / "urg"), "--odom-link", str(tmp_path / "odo"), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        first = sim.stdout.readline()
        second = sim.stdout.readline()
        assert first.startswith(b"/dev/") and second.startswith(b"/dev/"), sim.stderr.read()
        log = tmp_path / "run.irlog"
        rec = subprocess.run(
            [sys.executable, "-m", "irmap_gui.cli", "record", "--scip", str(tmp_path / "urg"),
             "--odom-port", str(tmp_path / "odo"), "-o", str(log), "--scans", "12", "--json",
             "--quiet"], capture_output=True, env=env, timeout=120)
        assert rec.returncode == 0, rec.stderr
        summary = json.loads(rec.stdout.decode().strip().splitlines()[-1])
    finally:
        sim.terminate()
        sim.wait(10)
    assert is_scip_log(read_log(log).meta)
    run = load_scip_log(log)
    assert len(run.scans) >= 12 and run.with_pose >= 10
    assert run.scip_stats.bad_replies == 0 and run.spec.n_beams == 682
    # what the summary says is in the log is what the log holds
    assert summary["on_disk"]["scans"] == len(run.scans)
    assert run.session.version["PROD"].endswith("URG-04LX")


@pytest.mark.parametrize("argv, words", [
    (["simulate", "--sensor", "urg-04lx", "--tcp", "0"], "goes with --pty"),
    (["simulate", "--pty", "--odom-link", "/tmp/x"], "go with --sensor urg-04lx"),
    (["record", "/dev/null", "-o", "x.irlog", "--odom-port", "/dev/null"], "goes with --scip"),
])
def test_cli_option_errors(argv, words, tmp_path, capsys, monkeypatch):
    from irmap_gui.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(argv) != 0
    assert words in capsys.readouterr().err


def test_unplug_and_reconnect_sets_the_device_up_again(tmp_path):
    link_path = tmp_path / "urg"
    runner = start_pty("lecture_room", link=link_path)
    c = _Collect(2)
    link = ScipLink(str(link_path), on_scans=c.on_scans, on_event=c.on_event)
    try:
        assert c.enough.wait(WAIT_S)
        runner.stop()
        assert c.gone.wait(WAIT_S)
        runner = start_pty("lecture_room", link=link_path)   # plugged in again
        c.enough.clear()
        c.n = len(c.scans) + 2
        link.reconnect()
        assert c.enough.wait(WAIT_S), c.events
        assert link.ready
        kinds = [e.kind for e in c.events]
        assert kinds.count("connected") == 2 and kinds.count("disconnected") == 1, kinds
        seqs = [s.seq for s in c.scans]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    finally:
        link.close()
        runner.stop()


def test_recorded_run_replays_to_the_same_scans(tmp_path):
    from irmap_gui.store.readers.scip_log import load_scip_log
    from irmap_gui.store.recorder import Recorder

    runner = start_pty("lecture_room", seed=2)
    log = tmp_path / "urg.irlog"
    rec = Recorder(log, meta={"protocol": "scip2"}, marker=False)
    c = _Collect(6)

    def on_event(ev):
        c.on_event(ev)
        rec.link_event(ev)
    try:
        link = ScipLink(runner.path, on_bytes=rec.rx, on_sent=rec.tx, on_event=on_event,
                        on_scans=c.on_scans)
        assert c.enough.wait(WAIT_S)
        link.close()
    finally:
        runner.stop()
        rec.close()
    run = load_scip_log(log)
    live = {s.seq: s for s in c.scans}
    assert len(run.scans) >= len(live)
    for s in run.scans[: len(live)]:
        a = live[s.seq]
        # host times within the device clock's 1 ms (the log keeps µs: a tie between two
        # TM round trips may fall the other way)
        assert s.t_s == a.t_s and s.host_t_s == pytest.approx(a.host_t_s, abs=1.5e-3)
        np.testing.assert_array_equal(s.ranges_cm, a.ranges_cm)
        assert s.pose is None                      # no odometry port: no pose


def test_without_set_up_a_streaming_scanner_is_only_listened_to():
    runner = start_pty("lecture_room")
    first = _Collect(2)
    try:
        link = ScipLink(runner.path, on_scans=first.on_scans)
        assert first.enough.wait(WAIT_S)
        link.close()                       # the scanner goes on streaming MD
        sent = []
        again = _Collect(3)
        quiet = ScipLink(runner.path, on_scans=again.on_scans, setup=False,
                         on_sent=lambda line, t: sent.append(line))
        assert again.enough.wait(WAIT_S)
        quiet.close()
        assert sent == [] and not quiet.ready
        assert all(s.ranges_cm.shape == (682,) for s in again.scans)
    finally:
        runner.stop()


def test_on_disk_counts_scip_scans_across_read_blocks(tmp_path):
    """SCIP replies counted from the log's bytes, also where a reply's echo and
    status fall on both sides of a 1 MiB read block."""
    from irmap_gui.commands.record import on_disk

    lines = [b"#irlog 1 {}\n"]
    expected = 0
    i = 0
    while i < 60_000:  # about 3 MiB: three read blocks
        t = f"{1000 + i * 0.1:.6f}".encode()
        if i % 7 == 3:
            lines += [t + b" RX MD0044072501000\\n\n", t + b" RX 00P\\n\n"]  # the command's ack
        elif i % 11 == 5:
            lines += [t + b" RX GD0044072501\\n\n", t + b" RX 00P\\n\n", t + b" RX 0a1b2\\n\n"]
            expected += 1
        else:
            lines += [t + b" RX MD0044072501000\\n\n", t + b" RX 99b\\n\n",
                      t + b" RX " + b"0" * 64 + b"0\\n\n"]
            expected += 1
        i += 1
    log = tmp_path / "scip.irlog"
    log.write_bytes(b"".join(lines))
    assert log.stat().st_size > 2 << 20
    assert on_disk(log)["scans"] == expected
