"""The plain transcriptions that ``irmap bench --compare`` measures the mapper
against (irmap_gui.core.kernels.plain) map what the mapper maps: the same
cells, and the same map within the kernel tests' tolerance (log-odds; the
hit/miss model exactly; the odds one within a looser 1e-5, its products and
clamp being taken in odds)."""

import dataclasses

import numpy as np
import pytest

from irmap_gui.commands.bench import workload
from irmap_gui.commands.bench_compare import reference_inputs, run_reference, scattered_poses
from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.sensors import load_sensor, settings_for


def _case(kind, mapping, n_scans=25, seed=3):
    spec = load_sensor("lms200" if kind == "lms200" else "pb9-01")
    s = settings_for(spec, MapperSettings(mapping=mapping, correction="raw", deskew=False))
    margin = spec.r_max_cm + 20.0
    if kind == "scattered":
        s = dataclasses.replace(s, size_cm=1750.0 + 2 * margin).validate()
        poses = scattered_poses(n_scans, seed, margin, margin + 1750.0)
        rng = np.random.default_rng(seed)
        ranges = rng.uniform(10.0, 300.0, (n_scans, spec.n_beams))
        # some beams with no return, so that their ratios are checked too
        ranges[rng.random(ranges.shape) < 0.1] = np.nan
    else:
        extra = max(0.0, spec.r_max_cm - MapperSettings.r_max_cm)
        s = dataclasses.replace(s, size_cm=s.size_cm + 2 * extra, no_return="pass").validate()
        poses, ranges = workload(n_scans, seed, s.grid_cells, s.cell_cm, spec=spec)
        # the path's scans overlap: later scans read the evidence of earlier ones
    m = Mapper(s, spec=spec)
    inputs = reference_inputs(m, poses, ranges)
    m.run(poses, ranges)
    assert not m.stats.grid_growths
    return m, inputs


@pytest.mark.parametrize("kind", ["path", "scattered", "lms200"])
def test_plain_log_odds_maps_the_mappers_map(kind):
    m, inputs = _case(kind, "bayes")
    grid = np.zeros_like(m.grid.log_odds)
    cells = run_reference("plain_log_odds", m, grid, inputs)
    assert cells == int(m.grid.counts.sum())
    assert np.count_nonzero(grid) > 1000
    np.testing.assert_allclose(grid, m.grid.log_odds, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("kind", ["path", "scattered", "lms200"])
def test_plain_odds_maps_the_mappers_map_within_a_looser_tolerance(kind):
    m, inputs = _case(kind, "bayes")
    odds = np.ones_like(m.grid.log_odds)
    cells = run_reference("plain_odds", m, odds, inputs)
    assert cells == int(m.grid.counts.sum())
    np.testing.assert_allclose(np.log(odds), m.grid.log_odds, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("kind", ["path", "scattered"])
def test_plain_hit_miss_is_the_inverse_mapping(kind):
    m, inputs = _case(kind, "inverse")
    grid = np.zeros_like(m.grid.log_odds)
    cells = run_reference("plain_hit_miss", m, grid, inputs)
    assert cells == int(m.grid.counts.sum())
    np.testing.assert_array_equal(grid, m.grid.log_odds)


def test_a_wrong_map_is_caught():
    """The comparison above can fail: a reference fed other readings differs."""
    m, inputs = _case("path", "bayes")
    inputs = list(inputs)
    inputs[-2] = inputs[-2] * 1.01
    grid = np.zeros_like(m.grid.log_odds)
    run_reference("plain_log_odds", m, grid, tuple(inputs))
    assert not np.allclose(grid, m.grid.log_odds, rtol=1e-6, atol=1e-9)


def test_bench_compare_json_carries_the_ratios(capsys):
    import json

    from irmap_gui.cli import main

    assert main(["bench", "--compare", "--json", "--scans", "12", "--repeats", "1"]) == 0
    res = json.loads(capsys.readouterr().out)
    names = [w["workload"] for w in res["workloads"]]
    assert names == ["paper path", "scattered", "lms200 8 m", "urg-04lx"]
    beams = [w["beams"] for w in res["workloads"]]
    assert beams[1] == 92 and beams[2] == 180 and beams[3] == 682
    for w in res["workloads"]:
        impl = w["implementations"]
        # the bayes references trace the mapper's cells
        assert impl["plain_log_odds"]["cells_per_scan"] == impl["plain_odds"]["cells_per_scan"] == w["cells_per_scan"]
        assert impl["plain_hit_miss"]["cells_per_scan"] == impl["mapper_inverse"]["cells_per_scan"]
        assert set(w["ratios"]) == {"mapper_vs_plain_log_odds", "mapper_vs_plain_odds", "inverse_vs_plain_hit_miss"}
        assert all(v > 0 for v in w["ratios"].values())
    assert main(["bench", "--compare", "--scans", "3"]) == 2
    assert "at least 10" in capsys.readouterr().err
