"""Replay: the same frames and counts as live, random access, pacing."""

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from irmap_gui.core.spec import PB9_01
from irmap_gui.device import protocol as P
from irmap_gui.device.assembler import ScanAssembler
from irmap_gui.store.irlog import LineRecorder, LogWriter
from irmap_gui.store.replay import Replay, check_speed, replay_clock

N = 91


def robot_bytes(n_scans: int, seq0: int = 0, t0_ms: int = 0, seed: int = 0) -> list[bytes]:
    """Lines of a robot driving a circle: ID, then ODO + SCAN per 160 ms."""
    rng = np.random.default_rng(seed)
    lines = [P.encode_identity()]
    for k in range(n_scans):
        t = t0_ms + 160 * k
        th = 0.05 * k
        lines.append(P.encode_odometry(t, int(3300 + 1000 * math.sin(th)),
                                       int(-3300 + 1000 * math.cos(th)),
                                       int(math.degrees(th) * 1000), 10 * k, 11 * k))
        ranges = rng.integers(80, 3000, N)
        ranges[rng.random(N) < 0.05] = 0
        lines.append(P.encode_scan(seq0 + k, t + 80, ranges.tolist()))  # between two ODO
    th = 0.05 * n_scans  # the odometry after the last scan, on the same circle
    lines.append(P.encode_odometry(t0_ms + 160 * n_scans, int(3300 + 1000 * math.sin(th)),
                                   int(-3300 + 1000 * math.cos(th)),
                                   int(math.degrees(th) * 1000), 10 * n_scans, 11 * n_scans))
    return lines


def write_log(path, chunks_with_events, t0=1000.0, dt=0.08):
    """Write a log the way the live recorder does; returns the bytes received."""
    received = bytearray()
    with LogWriter(path, meta={"port": "test"}) as w:
        rec = LineRecorder(w)
        t = t0
        for item in chunks_with_events:
            t += dt
            if isinstance(item, dict):
                if item["event"] == "disconnected":
                    rec.flush(t)
                w.write_event(host_t_s=t, **item)
            else:
                rec.feed(item, t)
                received += item
        rec.flush(t + dt)
    return bytes(received)


def live_scans(chunks_with_events):
    """What the live path gives for the same bytes (decoder + assembler)."""
    dec, asm = P.FrameDecoder(), ScanAssembler(PB9_01)
    out = []
    for item in chunks_with_events:
        if isinstance(item, dict):
            if item["event"] == "disconnected":
                dec.end_of_stream()
                out += asm.flush_scans()
                asm.restart()
            continue
        for f in dec.feed(item):
            out += asm.push(f)
    dec.end_of_stream()
    out += asm.flush_scans()
    return out, dec.stats


def damaged_session():
    """Two connections, with noise, bad frames and a line cut by the disconnect."""
    lines = robot_bytes(60)
    bad = bytearray(lines[22])  # the scan with seq 10
    bad[12] ^= 0x04  # one flipped bit: crc_mismatch
    lines[22] = bytes(bad)
    lines.insert(30, b"\x00\xffnoise at power-up\r\n")
    lines.insert(40, lines[40][:25] + b"\r\n")  # a cut frame: bad syntax
    session = [{"event": "connected", "port": "test"}]
    # deliver in irregular chunks, like a serial port
    blob = b"".join(lines)
    rng = random.Random(5)
    pos = 0
    while pos < len(blob):
        n = rng.randrange(1, 700)
        session.append(blob[pos:pos + n])
        pos += n
    session.append(P.encode_scan(60, 60 * 160 + 80, [1000] * N)[:30])  # cut by the pulled cable
    session.append({"event": "disconnected", "reason": "device disconnected"})
    session.append({"event": "connected", "port": "test"})
    session += robot_bytes(40, seq0=0, t0_ms=0, seed=1)  # the device restarted
    return session


@pytest.fixture
def damaged_log(tmp_path):
    session = damaged_session()
    path = tmp_path / "damaged.irlog"
    write_log(path, session)
    return path, session


def same_scan(a, b):
    return (a.seq == b.seq and a.t_s == b.t_s and a.pose == b.pose
            and np.array_equal(a.ranges_cm, b.ranges_cm, equal_nan=True))


def test_replay_gives_the_live_frames_and_counts(damaged_log):
    path, session = damaged_log
    rp = Replay(path)
    expected, live_stats = live_scans(session)
    assert rp.n_scans == len(expected) == 100 - 1  # the damaged scan is lost, nothing else
    got = list(rp.iter_scans())
    assert all(same_scan(a, b) for a, b in zip(got, expected))
    assert rp.decoder_stats == live_stats
    assert rp.decoder_stats.rejected == {"crc_mismatch": 1, "no_start": 1, "no_checksum": 1,
                                         "truncated": 1}
    assert rp.bad_frames == 4
    assert rp.assembler_stats.dropped == 1 and rp.assembler_stats.restarts >= 1
    assert rp.problems == []


def test_random_access_matches_sequential_reading(damaged_log):
    path, _ = damaged_log
    rp = Replay(path, checkpoint_every=7)
    seq = list(rp.iter_scans())
    assert len(seq) == rp.n_scans
    order = list(range(rp.n_scans))
    random.Random(2).shuffle(order)
    for i in order:
        assert same_scan(rp.scan(i), seq[i])
    assert same_scan(rp[-1], seq[-1])
    for start in (0, 1, 6, 7, 8, 50, rp.n_scans - 1):
        tail = list(rp.iter_scans(start))
        assert len(tail) == rp.n_scans - start and all(same_scan(a, b) for a, b in zip(tail, seq[start:]))
    with pytest.raises(IndexError, match="outside"):
        rp.scan(rp.n_scans)


def test_index_arrays_describe_the_scans(damaged_log):
    path, _ = damaged_log
    rp = Replay(path)
    scans = list(rp.iter_scans())
    assert np.array_equal(rp.scan_seqs, [s.seq for s in scans])
    assert np.array_equal(rp.scan_device_times, [s.t_s for s in scans])
    assert np.array_equal(rp.scan_host_times, [s.host_t_s for s in scans])
    assert np.all(np.diff(rp.scan_host_times) >= 0)
    assert not rp.scan_host_times.flags.writeable


def _counting_replay():
    """A Replay subclass that counts the log records it decodes (in ``processed``)."""

    class Counting(Replay):
        processed = 0

        @staticmethod
        def _process(rec, index, dec, asm, frames_out=None):
            Counting.processed += 1
            return Replay._process(rec, index, dec, asm, frames_out)

    return Counting


def test_seeking_reads_only_from_the_nearest_checkpoint(damaged_log):
    path, _ = damaged_log

    Counting = _counting_replay()
    rp = Counting(path, checkpoint_every=4)
    total = Counting.processed
    Counting.processed = 0
    rp.scan(rp.n_scans - 2)
    # a scan spans ~2 records (ODO + SCAN) plus chunking: far less than the whole log
    assert 0 < Counting.processed < 20 < total


def test_a_torn_last_line_is_reported_and_the_scans_before_kept(tmp_path):
    path = tmp_path / "torn.irlog"
    write_log(path, [P.encode_identity()] + robot_bytes(10)[1:])
    data = path.read_bytes()
    path.write_bytes(data[:-7])
    rp = Replay(path)
    (p,) = rp.problems
    assert "cut off" in str(p) and str(path) in str(p)
    assert rp.n_scans == 10  # the cut line was the final odometry: the last scan is flushed


def test_events_are_indexed_by_the_scans_that_arrived_before(tmp_path):
    lines = robot_bytes(30)
    session = [lines[0]]
    for k in range(30):
        if k == 10:
            session.append({"event": "station_begin", "index": 0, "true_cm": 50.0})
        if k == 20:
            session.append({"event": "station_end", "index": 0, "accepted": True})
        session += lines[1 + 2 * k: 3 + 2 * k]
    session.append(lines[-1])
    path = tmp_path / "cal.irlog"
    write_log(path, session)
    rp = Replay(path)
    (b,) = rp.events_named("station_begin")
    (e,) = rp.events_named("station_end")
    assert b.fields == {"index": 0, "true_cm": 50.0} and e.fields["accepted"] is True
    assert (b.scans_before, e.scans_before) == (10, 20)
    assert list(rp.scan_seqs[b.scans_before:e.scans_before]) == list(range(10, 20))


def test_empty_log_has_no_scans(tmp_path):
    path = tmp_path / "empty.irlog"
    LogWriter(path).close()
    rp = Replay(path)
    assert rp.n_scans == 0 and list(rp.iter_scans()) == [] and rp.duration_s == 0.0


# -- the replay clock (playing at the recorded pace is tested in tests/pipeline) --

def test_replay_clock_shortens_long_gaps_and_never_goes_back():
    t = [10.0, 10.16, 10.32, 40.0, 40.16, 40.1, 41.0]
    np.testing.assert_allclose(replay_clock(t, max_gap_s=2.0),
                               [0, 0.16, 0.32, 2.32, 2.48, 2.48, 3.38])
    # the default: pauses longer than a second play as one second
    np.testing.assert_allclose(replay_clock([0.0, 0.16, 30.0, 30.16]), [0, 0.16, 1.16, 1.32])


def test_an_unknown_time_counts_as_one_scan_period():
    period = PB9_01.scan_period_s
    np.testing.assert_allclose(replay_clock([5.0, np.nan, 5.32, 5.48]),
                               [0, period, 2 * period, 2 * period + 0.16])
    assert replay_clock([]).size == 0 and list(replay_clock([7.0])) == [0.0]


@pytest.mark.parametrize("bad", [0.1, 17, 0, -1, float("nan")])
def test_speed_outside_the_range_is_refused(bad):
    with pytest.raises(ValueError, match="between 0.25 and 16"):
        check_speed(bad)
    assert check_speed(None) is None and check_speed(4) == 4.0


_FUZZ_LINES = robot_bytes(15)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=12),
       st.integers(0, 10**6))
def test_damaged_logs_never_crash_the_replay(tmp_path_factory, edits, cut):
    path = tmp_path_factory.mktemp("fuzz") / "f.irlog"
    write_log(path, _FUZZ_LINES)
    data = bytearray(path.read_bytes())
    header_end = data.index(b"\n") + 1
    for pos, value in edits:
        data[header_end + pos % (len(data) - header_end)] = value
    data = data[:max(header_end, len(data) - cut % 400)]
    path.write_bytes(bytes(data))
    rp = Replay(path, checkpoint_every=3)
    scans = list(rp.iter_scans())
    assert len(scans) == rp.n_scans <= 15
    if rp.n_scans:
        assert same_scan(rp.scan(rp.n_scans - 1), scans[-1])
    for p in rp.problems:
        assert str(p).startswith(f"{path}:")


def test_indexing_can_be_cancelled(tmp_path):
    from irmap_gui.store.replay import ReplayCancelled

    path = tmp_path / "long.irlog"
    write_log(path, robot_bytes(600))
    polls = []

    def cancel():
        polls.append(1)
        return len(polls) >= 2

    with pytest.raises(ReplayCancelled, match="cancelled"):
        Replay(path, cancel=cancel)
    assert len(polls) == 2
    assert Replay(path, cancel=lambda: False).n_scans == 600


def test_the_sample_log_replays_as_its_raw_bytes_decode(tmp_path):
    """The bundled paper run: Replay's counts equal a plain decode of its RX bytes."""
    from pathlib import Path

    from irmap_gui.store.irlog import read_log

    path = Path(__file__).resolve().parents[2] / "sample_logs" / "lecture_room.irlog"
    log = read_log(path)
    assert log.problems == []
    frames, stats = P.decode_all(b"".join(r.data for r in log.records if r.kind == "RX"))
    rp = Replay(path)
    assert rp.n_scans == 635 == sum(isinstance(f, P.ScanFrame) for f in frames)
    assert rp.decoder_stats.frames == stats.frames and rp.bad_frames == stats.bad_frames == 0
    assert list(rp.scan_seqs) == [f.seq for f in frames if isinstance(f, P.ScanFrame)]
    assert rp.identity is not None and rp.identity.n_beams == 91
    assert all(rp.scan(i).pose is not None for i in (0, 317, 634))
    assert 100.0 < rp.duration_s < 103.0  # 635 scans at 160 ms


def test_sequential_scan_calls_continue_instead_of_seeking(damaged_log):
    path, _ = damaged_log

    Counting = _counting_replay()
    rp = Counting(path, checkpoint_every=4)
    whole = Counting.processed
    Counting.processed = 0
    seq = [rp.scan(i) for i in range(rp.n_scans)]
    assert Counting.processed <= whole + 1  # one pass, not one seek per scan
    ref = list(Replay(path).iter_scans())
    assert all(same_scan(a, b) for a, b in zip(seq, ref)) and len(seq) == len(ref)
    assert same_scan(rp.scan(3), ref[3]) and same_scan(rp.scan(50), ref[50])


def test_decoded_scans_are_kept_up_to_the_cache_size_and_close_lets_the_file_go(damaged_log):
    path, _ = damaged_log
    Counting = _counting_replay()
    rp = Counting(path, checkpoint_every=4, cache_scans=5)
    first = [rp.scan(i) for i in range(rp.n_scans)]
    Counting.processed = 0
    assert all(rp.scan(i) is first[i] for i in range(5))  # kept: no decoding at all
    assert Counting.processed == 0
    again = rp.scan(rp.n_scans - 1)  # not kept: decoded again, the same scan
    assert Counting.processed > 0 and again is not first[-1] and same_scan(again, first[-1])
    rp.close()
    assert same_scan(rp.scan(6), first[6])  # reads again after close


def test_a_connected_event_logged_after_the_first_bytes_changes_nothing(tmp_path):
    """A recorder may log 'connected' once open() returned, after the reader took bytes."""
    first = robot_bytes(5)
    second = robot_bytes(5, seq0=100, t0_ms=50000, seed=3)
    session = first + [{"event": "disconnected", "reason": "cable"}]
    session += second[:2] + [{"event": "connected", "port": "test"}] + second[2:]
    path = tmp_path / "late.irlog"
    write_log(path, session)
    # live: a new decoder and assembler for each connection
    expected = []
    for part in (first, second):
        dec, asm = P.FrameDecoder(), ScanAssembler(PB9_01)
        for line in part:
            for f in dec.feed(line):
                expected += asm.push(f)
        expected += asm.flush_scans()
    got = list(Replay(path).iter_scans())
    assert len(got) == len(expected) == 10
    assert all(same_scan(a, b) for a, b in zip(got, expected))
    assert all(s.pose is not None for s in got)
