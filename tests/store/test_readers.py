"""CARMEN logs, ROS 2 bags and MCAP files of one simulated run, written by the formats' own
writers, replay with the same scans, and the same map, as the equivalent ``.irlog``."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, __import__("os").path.dirname(__file__))
import readers_data as rd  # noqa: E402

from irmap_gui.core.mapper import Mapper, MapperSettings  # noqa: E402
from irmap_gui.core.spec import PB9_01  # noqa: E402
from irmap_gui.device import protocol as wire  # noqa: E402
from irmap_gui.pipeline.sources import open_log_source  # noqa: E402
from irmap_gui.store.irlog import LogWriter  # noqa: E402
from irmap_gui.store.readers import LogReadError, detect_format, open_log_file  # noqa: E402
from irmap_gui.store.readers.base import spec_to_dict  # noqa: E402
from irmap_gui.store.readers.to_irlog import rounded_scans, write_irlog  # noqa: E402

N = 30


@pytest.fixture(scope="module")
def run():
    return rd.simulated_run(N)


@pytest.fixture(scope="module")
def files(run, tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    return {
        "carmen": rd.write_carmen(d / "run.log", run),
        "carmen_gz": rd.write_carmen(d / "run_flaser.gz", run, "FLASER", gz=True),
        "rosbag2": rd.write_bag(d / "bag", run),
        "mcap": rd.write_mcap(d / "run.mcap", run),
    }


def _equivalent_irlog(path, run, spec):
    """The run written as an .irlog by hand (wire frames), independent of the converter."""
    with LogWriter(path, {"sensor": spec_to_dict(spec)}) as w:
        w.write_rx(wire.encode_identity("x", "1", rd.N_BEAMS, -89500, 1000, 200), rd.T0)
        for k in range(len(run.t_s)):
            t_ms = int(round((run.t_s[k] - run.t_s[0]) * 1000))
            x, y, th = run.poses[k]
            w.write_rx(wire.encode_odometry(t_ms, round(x * 1000), round(y * 1000),
                                            round(math.degrees(th) * 1000)), run.t_s[k])
            mm = [0 if r > rd.MAX_M else round(r * 1000) for r in run.ranges_m[k]]
            w.write_rx(wire.encode_scan(k, t_ms, mm), run.t_s[k])
    return path


def _map(scans, spec):
    m = Mapper(MapperSettings(correction="raw"), spec=spec)
    for s in scans:
        m.step(s.pose, s.ranges_cm)
    return m.grid


def _same_map(a, b):
    assert a.log_odds.shape == b.log_odds.shape and (a.x0_cm, a.y0_cm) == (b.x0_cm, b.y0_cm)
    np.testing.assert_array_equal(a.counts, b.counts)
    np.testing.assert_allclose(a.log_odds, b.log_odds, rtol=0, atol=1e-9)
    assert np.count_nonzero(a.counts) > 500  # a real map, not two empty ones


@pytest.mark.parametrize("kind", ["carmen", "carmen_gz", "rosbag2", "mcap"])
def test_every_format_gives_the_map_of_the_equivalent_irlog(kind, files, run, tmp_path):
    path = files[kind]
    assert detect_format(path) == ("carmen" if kind.startswith("carmen") else kind)
    log = open_log_source(path, PB9_01)
    assert len(log) == N and not log.problems
    spec = log.spec
    assert spec.n_beams == rd.N_BEAMS
    assert math.isclose(spec.angular_step_deg, 1.0, rel_tol=1e-6)
    # beam 0 looks at -90 degrees (a fan not symmetric about the heading: the mount turns it)
    first = float(spec.beam_angles_rad[0]) + spec.mount.theta_rad
    assert math.isclose(first, -math.pi / 2, abs_tol=1e-6)
    assert spec.max_range_cm == pytest.approx(800.0)
    s = log.scan(5)
    assert s.pose.x_cm == pytest.approx(run.poses[5][0] * 100)
    assert s.pose.theta_rad == pytest.approx(run.poses[5][2])
    no_return = run.ranges_m[5] > rd.MAX_M
    assert np.array_equal(np.isnan(s.ranges_cm), no_return)
    np.testing.assert_allclose(s.ranges_cm[~no_return], run.ranges_m[5][~no_return] * 100, atol=1e-4)

    irlog = open_log_source(_equivalent_irlog(tmp_path / "eq.irlog", run, spec), PB9_01)
    assert irlog.spec == spec and len(irlog) == N and not irlog.device_problems
    reference = _map(irlog.iter_scans(), spec)
    _same_map(_map(rounded_scans(log), spec), reference)
    # and the converter's .irlog replays the same scans
    write_irlog(log, tmp_path / "conv.irlog")
    conv = open_log_source(tmp_path / "conv.irlog", PB9_01)
    assert conv.spec == spec and not conv.device_problems
    _same_map(_map(conv.iter_scans(), spec), reference)


def test_carmen_flaser_odometry_fields_are_the_pose(tmp_path, run):
    lines = rd.carmen_lines(run, "FLASER")
    # the laser pose (first three) differs from the odometry (next three): the odometry is used
    w = lines[5].split()
    w[1 + rd.N_BEAMS + 1] = "99.0"
    lines[5] = " ".join(w)
    p = tmp_path / "f.log"
    p.write_text("\n".join(lines) + "\n")
    log = open_log_file(p)
    assert log.scan(0).pose.x_cm == pytest.approx(run.poses[0][0] * 100)


def test_gzipped_carmen_is_recognised_whatever_its_name(files, tmp_path):
    p = tmp_path / "run.mcap"  # a misleading name
    p.write_bytes(files["carmen_gz"].read_bytes())
    assert detect_format(p) == "carmen"
    assert open_log_file(p).format == "carmen"


def test_not_a_log(tmp_path):
    p = tmp_path / "x.log"
    p.write_text("hello world\n")
    with pytest.raises(LogReadError, match=r"x\.log: not a log"):
        open_log_file(p)
    with pytest.raises(LogReadError, match="no such log file"):
        open_log_file(tmp_path / "missing.log")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogReadError, match="is a folder, not a file"):
        open_log_file(tmp_path / "empty")


def test_topic_choice_with_two_laserscan_topics(run, tmp_path):
    bag = rd.write_bag(tmp_path / "bag2", run, scan_topics=("/scan", "/scan_rear"))
    mc = rd.write_mcap(tmp_path / "two.mcap", run, scan_topics=("/scan", "/scan_rear"))
    for p in (bag, mc):
        with pytest.raises(LogReadError, match=r"several LaserScan topics \(/scan, /scan_rear\).*--scan-topic"):
            open_log_source(p, PB9_01)
        front = open_log_source(p, PB9_01, scan_topic="/scan")
        rear = open_log_source(p, PB9_01, scan_topic="/scan_rear")
        assert len(front) == len(rear) == N
        assert np.nanmax(rear.scan(0).ranges_cm) == pytest.approx(100.0)
        assert np.nanmax(front.scan(0).ranges_cm) > 200
        with pytest.raises(LogReadError, match="no LaserScan topic '/nope'"):
            open_log_source(p, PB9_01, scan_topic="/nope")


def test_tf_gives_the_pose(run, tmp_path):
    for p in (rd.write_bag(tmp_path / "tfbag", run, odom="tf"),
              rd.write_mcap(tmp_path / "tf.mcap", run, odom="tf")):
        log = open_log_source(p, PB9_01)
        assert log.meta["odom_topic"] == "/tf"
        assert log.scan(7).pose.y_cm == pytest.approx(run.poses[7][1] * 100)


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "irmap_gui.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_replay_json_has_the_irlog_keys_plus_format_and_sensor(files, tmp_path):
    from tests.short_logs import SAMPLE_LOG

    ref = _cli("replay", SAMPLE_LOG, "--json", "--quiet", "--scans", "3", cwd=tmp_path)
    assert ref.returncode == 0, ref.stderr
    keys = set(json.loads(ref.stdout))
    assert {"format", "sensor"} <= keys
    for kind in ("carmen_gz", "rosbag2"):
        r = _cli("replay", files[kind], "--json", "--quiet", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        d = json.loads(r.stdout)
        assert set(d) == keys
        assert d["scans"] == N and d["mapped_scans"] == N
        assert d["format"] == ("carmen" if kind.startswith("carmen") else kind)
        assert d["sensor"]["n_beams"] == rd.N_BEAMS


@pytest.mark.parametrize("kind", ["carmen", "rosbag2", "mcap"])
def test_scans_are_held_as_arrays_and_give_back_the_floats_of_the_file(kind, files, run):
    log = open_log_source(files[kind], PB9_01)
    table = log.scans
    # a scan costs its numbers: ranges as the file has them, seven numbers besides
    itemsize = 8 if kind == "carmen" else 4   # text is float64, a LaserScan float32
    assert table.ranges.dtype.itemsize == itemsize
    assert table.nbytes == N * (rd.N_BEAMS * itemsize + 7 * 8)
    for k in (0, 5, N - 1):
        s = log.scan(k)
        r = run.ranges_m[k]
        if kind != "carmen":
            r = r.astype(np.float32).astype(float)   # what the LaserScan carried
        expect = np.where(run.ranges_m[k] > rd.MAX_M, np.nan, r * 100.0)
        np.testing.assert_array_equal(s.ranges_cm, expect)   # the same floats, NaN where no return
        assert s.seq == k and s.t_s == pytest.approx(run.t_s[k]) and s.ranges_cm.dtype == float
    assert [s.seq for s in log.iter_scans(N - 3)] == [N - 3, N - 2, N - 1]


def test_a_read_log_of_scans_gives_them_back_exactly(tmp_path):
    from irmap_gui.core.scan import Pose, Scan
    from irmap_gui.store.readers.base import ReadLog, ScanTable

    rng = np.random.default_rng(3)
    scans = [Scan(7 + i, 0.1 * i + 1e-7, np.where(rng.random(PB9_01.n_beams) < 0.2, np.nan,
                                                  rng.random(PB9_01.n_beams) * 300),
                  None if i == 1 else Pose(rng.random(), -rng.random(), 3.0 * i), 1e9 + i / 3)
             for i in range(5)]
    log = ReadLog(tmp_path / "x.log", "scip2", PB9_01, scans, [])
    assert isinstance(log.scans, ScanTable) and len(log) == 5
    np.testing.assert_array_equal(log.host_times, [s.host_t_s for s in scans])
    for a, b in zip(scans, log.iter_scans()):
        assert (b.seq, b.t_s, b.pose, b.host_t_s) == (a.seq, a.t_s, a.pose, a.host_t_s)
        np.testing.assert_array_equal(b.ranges_cm, a.ranges_cm)
    assert log.scan(-1).seq == 11
    with pytest.raises(IndexError):
        log.scan(5)
