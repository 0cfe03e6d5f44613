"""``Mapper(threads=2)``: the geometry of the next scans traced in a second
thread while this one merges (irmap_gui.core.kernels.pipelined) gives the
one-thread map bit for bit: log-odds, counts, the changed region, the last
scan's local map and the counters."""

import dataclasses
import threading

import numpy as np
import pytest

from irmap_gui.commands.bench import workload
from irmap_gui.commands.bench_compare import scattered_poses
from irmap_gui.core.kernels import pipelined
from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.sensors import load_sensor, settings_for
from irmap_gui.core.spec import PB9_01


def _case(kind, n_scans):
    spec = load_sensor({"lms200": "lms200", "urg": "urg-04lx"}.get(kind, "pb9-01"))
    s = settings_for(spec, MapperSettings(mapping="bayes", correction="raw", no_return="pass"))
    margin = spec.r_max_cm + 20.0
    if kind == "scattered":
        s = dataclasses.replace(s, size_cm=1750.0 + 2 * margin).validate()
        poses = scattered_poses(n_scans, 4, margin, margin + 1750.0)
        ranges = np.random.default_rng(4).uniform(10.0, 300.0, (n_scans, spec.n_beams))
    else:
        extra = max(0.0, spec.r_max_cm - MapperSettings.r_max_cm)
        s = dataclasses.replace(s, size_cm=s.size_cm + 2 * extra).validate()
        poses, ranges = workload(n_scans, 4, s.grid_cells, s.cell_cm, spec=spec)
    rng = np.random.default_rng(5)
    # beams with no return, and scans that are skipped (no pose)
    ranges[rng.random(ranges.shape) < 0.1] = np.nan
    poses[rng.random(n_scans) < 0.05] = np.nan
    return spec, s, poses, ranges


def _same(a: Mapper, b: Mapper):
    assert np.array_equal(a.grid.log_odds, b.grid.log_odds)
    assert np.array_equal(a.grid.counts, b.grid.counts)
    assert a.stats == b.stats
    ra, la = a.local_map()
    rb, lb = b.local_map()
    assert ra == rb
    assert np.array_equal(la, lb)


@pytest.mark.parametrize("kind,n_scans", [("path", 400), ("scattered", 300), ("lms200", 200), ("urg", 120)])
def test_two_threads_map_the_one_thread_map_bit_for_bit(kind, n_scans):
    spec, s, poses, ranges = _case(kind, n_scans)
    one = Mapper(s, spec=spec)
    two = Mapper(s, spec=spec, threads=2)
    half = n_scans // 2
    for sl in (slice(0, half), slice(half, None)):
        assert one.run(poses[sl], ranges[sl]) == two.run(poses[sl], ranges[sl])
        _same(one, two)
    # a step after a threaded run starts from the same local map
    assert one.step(poses[1], ranges[1]) == two.step(poses[1], ranges[1])
    _same(one, two)
    assert np.count_nonzero(two.grid.log_odds) > 1000
    two._two.close()


def test_the_geometry_is_traced_in_another_thread(monkeypatch):
    spec, s, poses, ranges = _case("path", 200)
    names = set()
    real = pipelined.trace_batch

    def spy(*args):
        names.add(threading.current_thread().name)
        return real(*args)

    monkeypatch.setattr(pipelined, "trace_batch", spy)
    m = Mapper(s, spec=spec, threads=2)
    m.run(poses, ranges)
    assert names and threading.current_thread().name not in names


def test_an_error_in_the_trace_thread_reaches_the_caller_and_the_mapper_goes_on(monkeypatch):
    spec, s, poses, ranges = _case("path", 200)
    real = pipelined.trace_batch
    calls = []

    def failing(*args):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("trace failed")
        return real(*args)

    monkeypatch.setattr(pipelined, "trace_batch", failing)
    m = Mapper(s, spec=spec, threads=2)
    with pytest.raises(RuntimeError, match="trace failed"):
        m.run(poses, ranges)
    monkeypatch.setattr(pipelined, "trace_batch", real)
    m.reset()
    m.run(poses, ranges)
    one = Mapper(s, spec=spec)
    one.run(poses, ranges)
    _same(one, m)


def test_threads_other_than_one_or_two_are_refused():
    with pytest.raises(ValueError, match="threads must be 1 or 2"):
        Mapper(spec=PB9_01, threads=3)
    m = Mapper(spec=PB9_01, threads=2)
    assert m.copy().threads == 2


def test_bench_reports_one_and_two_threads_apart(capsys):
    import json

    from irmap_gui.cli import main

    assert main(["bench", "--compare", "--json", "--scans", "12", "--repeats", "1", "--threads", "2"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["threads"] == 2
    for w in res["workloads"]:
        t = w["two_threads"]
        assert t["scans_per_s_1t"] > 0 and t["scans_per_s_2t"] > 0 and t["two_vs_one"] > 0
        # a ratio of two CPU times, each thread's measured: positive, finite
        assert 0 < t["bound_2t_vs_1t"] < 50
        assert t["bit_identical"] is True
    # one thread: no two-thread figures
    assert main(["bench", "--compare", "--json", "--scans", "10", "--repeats", "1"]) == 0
    assert "two_threads" not in json.loads(capsys.readouterr().out)["workloads"][0]
