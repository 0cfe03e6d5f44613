"""A laser log maps with its own sensor's defaults: no corrector (raw) and its
own R_max, not the PB9-01's network and 300 cm; explicit options still win,
and an ``.irlog`` of the PB9-01 maps as it always did."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from irmap_gui import cli
from irmap_gui.core.spec import PB9_01

sys.path.insert(0, str(Path(__file__).resolve().parent))
import readers_data as rd  # noqa: E402
from tests.short_logs import write_short_log  # noqa: E402

N = 12


def irmap(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("laser")
    run = rd.simulated_run(N, seed=3)
    return {"carmen": rd.write_carmen(d / "run.clf", run), "mcap": rd.write_mcap(d / "run.mcap", run),
            "pb9": write_short_log(d / "pb9.irlog", 30)}


@pytest.mark.parametrize("fmt", ["carmen", "mcap"])
def test_laser_log_replays_raw_with_its_own_range(fmt, logs, capsys):
    r = irmap(capsys, "replay", logs[fmt], "--json", "--quiet")
    assert r["correction"] == "raw"
    assert r["r_max_cm"] == rd.MAX_M * 100.0
    assert r["sensor"]["name"] == "log"


def test_explicit_options_win_over_the_logs_sensor(logs, capsys):
    r = irmap(capsys, "replay", logs["carmen"], "--json", "--quiet", "--correction", "nn",
              "--r-max-cm", "400")
    assert r["correction"] == "nn" and r["r_max_cm"] == 400.0


def test_converted_laser_log_keeps_its_sensors_defaults(logs, tmp_path, capsys):
    out = tmp_path / "conv.irlog"
    assert cli.main(["convert", str(logs["carmen"]), "-o", str(out), "--quiet"]) == 0
    capsys.readouterr()
    r = irmap(capsys, "replay", out, "--json", "--quiet")
    assert r["correction"] == "raw" and r["r_max_cm"] == rd.MAX_M * 100.0


def test_pb9_irlog_keeps_the_network_and_300_cm(logs, capsys):
    r = irmap(capsys, "replay", logs["pb9"], "--json", "--quiet")
    assert r["correction"] == "nn" and r["r_max_cm"] == 300.0


def test_evaluate_takes_the_logs_sensor_defaults(logs, capsys):
    r = irmap(capsys, "evaluate", logs["pb9"], "--json", "--quiet", "--world", "lecture_room")
    assert [(x["correction"], x["settings"]["r_max_cm"]) for x in r["results"]] == [("nn", 300.0)]
    r = irmap(capsys, "evaluate", logs["carmen"], "--json", "--quiet", "--world", "lecture_room")
    assert [(x["correction"], x["settings"]["r_max_cm"]) for x in r["results"]] == [("raw", 800.0)]
    r = irmap(capsys, "evaluate", logs["carmen"], "--json", "--quiet", "--world", "lecture_room",
              "--correction", "nn", "--r-max-cm", "350")
    assert [(x["correction"], x["settings"]["r_max_cm"]) for x in r["results"]] == [("nn", 350.0)]


def test_pipeline_open_log_maps_a_laser_log_with_its_sensor(logs, tmp_path):
    from irmap_gui.pipeline import Pipeline

    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, publish_hz=1e6)
    try:
        p.open_log(logs["carmen"])
        assert p.settings.r_max_cm == rd.MAX_M * 100.0
        raw = np.full(p.spec.n_beams, 123.4)
        assert p.mapper.classify(raw)[0][0] == pytest.approx(123.4)  # no network
        p.open_log(logs["pb9"])  # the PB9-01 again: its network
        assert p.mapper.classify(np.full(91, 123.4))[0][0] != pytest.approx(123.4)
        assert p.settings.r_max_cm == 300.0
    finally:
        p.close()
