"""Bad, truncated and malformed logs: a clear error naming file and place, the prefix kept."""

from __future__ import annotations

import gzip
import os
import shutil
import sqlite3
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, os.path.dirname(__file__))
import readers_data as rd  # noqa: E402

from irmap_gui.store.readers import LogReadError, open_log_file  # noqa: E402

N = 12
RUN = rd.simulated_run(N, seed=4)
TEXT = ("\n".join(rd.carmen_lines(RUN)) + "\n").encode("ascii")
# byte offset just after each laser line: how many whole scans a cut keeps
LASER_ENDS = [i + 1 for i in range(len(TEXT)) if TEXT[i] == 10
              and TEXT[TEXT.rfind(b"\n", 0, i) + 1:].startswith(b"ROBOTLASER1")]


def _scans_before(cut: int) -> int:
    return sum(1 for e in LASER_ENDS if e <= cut)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(min_value=1, max_value=len(TEXT) - 1))
def test_carmen_cut_anywhere_keeps_every_whole_scan(tmp_path, cut):
    p = tmp_path / "cut.log"
    p.write_bytes(TEXT[:cut])
    kept = _scans_before(cut)
    if kept == 0:
        with pytest.raises(LogReadError, match=r"cut\.log"):
            open_log_file(p)
        return
    log = open_log_file(p)
    assert len(log) == kept
    np.testing.assert_allclose(log.scan(kept - 1).pose.x_cm, RUN.poses[kept - 1][0] * 100)
    cut_mid_laser = cut not in LASER_ENDS and TEXT[TEXT.rfind(b"\n", 0, cut) + 1:].startswith(b"ROBOTLASER1")
    if cut_mid_laser:
        assert any("cut short" in str(q) and "cut.log: line" in str(q) for q in log.problems)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(min_value=20, max_value=10_000))
def test_gzipped_carmen_cut_keeps_the_prefix(tmp_path, cut):
    data = gzip.compress(TEXT)
    cut = min(cut, len(data) - 1)
    p = tmp_path / "cut.gz"
    p.write_bytes(data[:cut])
    try:
        log = open_log_file(p)
    except LogReadError as exc:
        assert "cut.gz" in str(exc)
        return
    assert len(log) <= N
    assert any("cut.gz" in str(q) for q in log.problems)
    for k in range(len(log)):
        assert log.scan(k).pose.x_cm == pytest.approx(RUN.poses[k][0] * 100)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(line=st.integers(min_value=0, max_value=2 * N + 3),
       garbage=st.sampled_from(["ROBOTLASER1 0 x y", "FLASER 3 1 2", "ODOM 1 2",
                                "ROBOTLASER1 0 -1.5 3.14 0.0174 8 0.01 0 999999 1",
                                "PARAM", "\x7f\x80 binary"]))
def test_garbage_lines_are_named_and_skipped(tmp_path, line, garbage):
    lines = rd.carmen_lines(RUN)
    lines.insert(line + 1, garbage)
    p = tmp_path / "g.log"
    p.write_bytes(("\n".join(lines) + "\n").encode("latin-1"))
    try:
        log = open_log_file(p)
    except LogReadError as exc:  # garbage in the first lines can make it not a CARMEN log
        assert "g.log" in str(exc)
        return
    assert len(log) == N
    assert [str(q) for q in log.problems] and f"g.log: line {line + 2}:" in str(log.problems[0])


def test_beam_count_change_is_reported(tmp_path):
    lines = rd.carmen_lines(RUN)
    i = next(k for k, t in enumerate(lines) if t.startswith("ROBOTLASER1"))
    lines.append(lines[i].replace(f" {rd.N_BEAMS} ", " 3 ", 1).split(" 0 ", 1)[0])
    p = tmp_path / "b.log"
    p.write_text("\n".join(lines) + "\n")
    log = open_log_file(p)
    assert len(log) == N and log.problems and "b.log: line" in str(log.problems[-1])


def test_huge_numbers_are_a_named_problem_not_an_overflow(tmp_path):
    # 1e307 m is finite as a float but not as centimetres, and no building is that large
    lines = ["FLASER 3 1e308 1.0 2.0 1e307 0 0 1e307 0 0 1.0 host 1.0",
             "FLASER 3 1e308 1.0 2.0 0.5 0 0 0.5 0 0 2.0 host 2.0"]
    p = tmp_path / "h.log"
    p.write_text("\n".join(lines) + "\n")
    with np.errstate(over="raise"):
        log = open_log_file(p)
    assert len(log) == 1 and np.isnan(log.scans.ranges[0, 0])
    assert "h.log: line" in str(log.problems[-1]) and "out of range" in str(log.problems[-1])


@pytest.fixture(scope="module")
def mcap_bytes(tmp_path_factory):
    p = rd.write_mcap(tmp_path_factory.mktemp("m") / "r.mcap", RUN)
    return p.read_bytes()


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frac=st.floats(min_value=0.02, max_value=0.99))
def test_mcap_cut_anywhere(tmp_path, mcap_bytes, frac):
    p = tmp_path / "cut.mcap"
    p.write_bytes(mcap_bytes[:int(len(mcap_bytes) * frac)])
    try:
        log = open_log_file(p)
    except LogReadError as exc:
        assert "cut.mcap" in str(exc)
        return
    assert 1 <= len(log) <= N
    assert any("cut.mcap" in str(q) for q in log.problems)
    for k in range(len(log)):
        if log.scan(k).pose is not None:
            assert log.scan(k).pose.x_cm == pytest.approx(RUN.poses[k][0] * 100)


def test_a_cut_mcap_of_several_chunks_keeps_the_scans_before_the_cut(tmp_path):
    # 1,600 scans: two 1 MB chunks; the cut falls in the second
    k = 1600 // N
    run = rd.Run(np.concatenate([RUN.t_s + j * 0.2 * N for j in range(k)]),
                 np.tile(RUN.poses, (k, 1)), np.tile(RUN.ranges_m, (k, 1)))
    data = rd.write_mcap(tmp_path / "whole.mcap", run).read_bytes()
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:int(len(data) * 0.8)])
    log = open_log_file(p)
    assert 500 <= len(log) < len(run.t_s)
    assert any("cut.mcap" in str(q) for q in log.problems)
    whole = open_log_file(tmp_path / "whole.mcap")
    for i in (0, len(log) // 2, len(log) - 1):
        a, b = log.scan(i), whole.scan(i)
        assert (a.t_s, a.pose) == (b.t_s, b.pose)
        np.testing.assert_array_equal(a.ranges_cm, b.ranges_cm)


def test_mcap_garbage_after_the_magic(tmp_path, mcap_bytes):
    p = tmp_path / "bad.mcap"
    p.write_bytes(mcap_bytes[:8] + os.urandom(200))
    with pytest.raises(LogReadError, match=r"bad\.mcap"):
        open_log_file(p)


def test_bag_with_a_damaged_message_and_a_bad_metadata(tmp_path):
    bag = rd.write_bag(tmp_path / "bag", RUN)
    db = next(bag.glob("*.db3"))
    con = sqlite3.connect(db)
    ids = [r[0] for r in con.execute("SELECT id FROM messages ORDER BY timestamp")]
    con.execute("UPDATE messages SET data = ? WHERE id = ?", (b"\x00\x01\x00", ids[5]))
    con.commit()
    con.close()
    log = open_log_file(bag)
    assert len(log) in (N, N - 1)
    assert log.problems and "bag: message" in str(log.problems[0])
    assert "cannot decode" in str(log.problems[0])
    # opening by its .db3 works as by the folder
    assert len(open_log_file(db)) == len(log)

    broken = tmp_path / "broken"
    shutil.copytree(bag, broken)
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    with pytest.raises(LogReadError, match=r"broken: not a readable ROS 2 bag"):
        open_log_file(broken)


def test_bag_cut_short(tmp_path):
    bag = rd.write_bag(tmp_path / "bag", RUN)
    db = next(bag.glob("*.db3"))
    data = db.read_bytes()
    db.write_bytes(data[: len(data) // 2])
    try:
        log = open_log_file(bag)
    except LogReadError as exc:
        assert "bag" in str(exc)
        return
    assert len(log) <= N


def test_a_signalling_nan_range_is_no_reading_and_no_warning():
    # float32 bit patterns of a damaged message: a signalling NaN warns when widened
    from types import SimpleNamespace

    from irmap_gui.store.readers.ros import ScanCollector

    ranges = np.array([1.0, 2.0, 0.0], dtype=np.float32)
    ranges.view(np.uint32)[2] = 0x7F800001
    msg = SimpleNamespace(ranges=ranges, angle_min=-0.5, angle_increment=0.5, range_min=0.1,
                          range_max=5.0, scan_time=0.1,
                          header=SimpleNamespace(stamp=SimpleNamespace(sec=1, nanosec=0)))
    c = ScanCollector("x.bag", "bag", None, "/scan", None)
    with np.errstate(all="raise"):
        c.laser(msg, 1.0, "message 1")
    assert c.records == 1 and not c.problems
