"""irmap evaluate: scores of a log's map against the world; the paper's claims on the sample run."""

import json
from pathlib import Path

import numpy as np
import pytest

from irmap_gui.cli import main
from irmap_gui.core.spec import PB9_01

SAMPLE = Path(__file__).resolve().parents[2] / "sample_logs" / "lecture_room.irlog"


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("eval") / "short.irlog"
    assert main(["simulate", "--log", str(path), "--scans", "150", "--seed", "9", "--quiet"]) == 0
    return path


def _json(capsys, argv):
    assert main(argv) == 0
    out = capsys.readouterr().out
    return json.loads(out)


def test_json_report_fields_and_consistency(short_log, capsys):
    rep = _json(capsys, ["evaluate", str(short_log), "--json", "--quiet", "--mapping", "bayes,direct"])
    assert rep["world"] == "lecture_room"  # taken from the log's header
    assert rep["scans"] == 150
    assert rep["grid"]["rows"] == 351 and rep["grid"]["cell_cm"] == 5.0
    assert [(r["mapping"], r["correction"]) for r in rep["results"]] == [("bayes", "nn"), ("direct", "nn")]
    for r in rep["results"]:
        assert r["precision"] == pytest.approx(r["n_correct_occupied"] / r["n_classed_occupied"])
        assert r["recall"] == pytest.approx(r["n_recalled"] / r["n_observable"])
        p, q = r["precision"], r["recall"]
        assert r["f1"] == pytest.approx(2 * p * q / (p + q))
        assert set(r["regions"]) == {"A", "B", "C", "room"}
        assert r["settings"]["mapping"] == r["mapping"]
    # region scores count subsets of the whole map's cells
    for r in rep["results"]:
        for name, reg in r["regions"].items():
            assert reg["n_observable"] <= r["n_observable"], name
            assert reg["n_classed_occupied"] <= r["n_classed_occupied"], name
            assert reg["n_known"] < r["n_known"], name


def test_text_table(short_log, capsys):
    assert main(["evaluate", str(short_log), "--quiet", "--mapping", "inverse", "--correction", "raw"]) == 0
    out = capsys.readouterr().out
    assert "precision" in out and "inverse  raw" in out and "by region, F1 / free accuracy" in out


def test_sample_run_reproduces_the_papers_claims(capsys):
    rep = _json(capsys, ["evaluate", str(SAMPLE), "--world", "lecture_room", "--json", "--quiet",
                         "--mapping", "all", "--correction", "all"])
    f1 = {(r["mapping"], r["correction"]): r["f1"] for r in rep["results"]}
    assert rep["scans"] == 635
    # claim 1: the NN correction improves the mappings that weigh evidence. Not
    # direct mapping: it keeps every reading, and raw readings (up to 15 cm long)
    # land inside the solid walls, which the ground truth counts as occupied.
    for m in ("bayes", "inverse"):
        assert f1[(m, "nn")] > f1[(m, "raw")] + 0.1
    # claim 2 at the one-cell tolerance, as irmap evaluate scores it
    assert f1[("bayes", "nn")] >= f1[("direct", "nn")] + 0.1
    # claim 2: direct mapping keeps the random error of every reading as
    # speckle around the surfaces (Fig. 10); the probabilistic map does not
    res = {(r["mapping"], r["correction"]): r for r in rep["results"]}
    assert res[("bayes", "nn")]["precision"] > res[("direct", "nn")]["precision"] + 0.1
    # claim 3: cabinet B (specular) is still mapped
    assert res[("bayes", "nn")]["regions"]["B"]["f1"] > 0.8


def test_no_return_option_reaches_the_mapper(short_log, capsys):
    rep = {}
    for rule in ("pass", "skip"):
        rep[rule] = _json(capsys, ["evaluate", str(short_log), "--json", "--quiet", "--no-return", rule])
        assert rep[rule]["results"][0]["settings"]["no_return"] == rule
    # without no-return evidence fewer cells are classed free
    assert rep["skip"]["results"][0]["n_classed_free"] < rep["pass"]["results"][0]["n_classed_free"]


@pytest.mark.parametrize("argv, needle", [
    (["evaluate", "missing.irlog", "--world", "lecture_room"], "no such log file"),
    (["evaluate", "{log}", "--mapping", "fancy"], "--mapping: fancy"),
    (["evaluate", "{log}", "--correction", "nn,magic"], "--correction: magic"),
    (["evaluate", "{log}", "--world", "atlantis"], "unknown world 'atlantis'"),
    (["evaluate", "{log}", "--alpha", "1.5"], "alpha"),
    (["evaluate", "{log}", "--calibration", "{nocal}"], "nocal.json"),
])
def test_errors_are_one_line(short_log, tmp_path, monkeypatch, capsys, argv, needle):
    monkeypatch.chdir(tmp_path)
    nocal = tmp_path / "nocal.json"
    nocal.write_text("{not json")
    argv = [a.format(log=short_log, nocal=nocal) for a in argv]
    assert main(argv + ["--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


def test_log_without_world_needs_world_option(tmp_path, capsys):
    from irmap_gui.store.irlog import LogWriter

    path = tmp_path / "bare.irlog"
    src = Path(SAMPLE).read_bytes().split(b"\n", 1)[1]  # the records without the header
    LogWriter(path, {"port": "/dev/ttyUSB0"}).close()  # a header naming no world
    with open(path, "ab") as fh:
        fh.write(src[:200000].rsplit(b"\n", 1)[0] + b"\n")
    assert main(["evaluate", str(path), "--quiet"]) == 2
    assert "--world" in capsys.readouterr().err


def test_error_png_per_mapping(short_log, tmp_path, capsys):
    from PIL import Image

    from irmap_gui.core.evaluate import ERROR_COLOURS

    out = tmp_path / "err.png"
    assert main(["evaluate", str(short_log), "--quiet", "--mapping", "bayes,direct", "--error-png", str(out)]) == 0
    capsys.readouterr()
    for name in ("err-bayes-nn.png", "err-direct-nn.png"):
        img = Image.open(tmp_path / name)
        a = np.asarray(img.convert("RGB"))
        assert a.shape == (351, 351, 3)
        colours = {tuple(int(v) for v in c) for c in a.reshape(-1, 3)}
        assert colours <= set(ERROR_COLOURS.values())
        assert ERROR_COLOURS["occupied_correct"] in colours and ERROR_COLOURS["free_correct"] in colours
    assert main(["evaluate", str(short_log), "--quiet", "--error-png", str(tmp_path / "no" / "x.png")]) == 2
    assert "no" in capsys.readouterr().err.split("folder", 1)[1]  # the missing folder is named


def test_offline_library_scores_as_the_command(short_log, capsys):
    """The command only prints what irmap_gui.pipeline.offline computes."""
    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.device.world import World
    from irmap_gui.pipeline.offline import load_scans, map_scans, score_map

    rep = _json(capsys, ["evaluate", str(short_log), "--json", "--quiet", "--mapping", "inverse"])
    scans, replay = load_scans(short_log, PB9_01)
    seen = []
    run = map_scans(Mapper(MapperSettings(mapping="inverse").validate(), spec=PB9_01), scans,
                    progress=seen.append)
    assert seen == list(range(1, len(scans) + 1)) and run.without_pose == 0
    scores = score_map(run.mapper.grid, World.load("lecture_room"), [s.pose for s in scans], PB9_01)
    assert scores["f1"] == rep["results"][0]["f1"]
    assert scores["regions"]["B"] == rep["results"][0]["regions"]["B"]


def test_offline_library_imports_neither_qt_nor_the_commands():
    import subprocess
    import sys

    code = ("import sys, irmap_gui.pipeline.offline; "
            "bad = [m for m in sys.modules if m.startswith(('PySide6', 'irmap_gui.commands'))]; "
            "print(bad); sys.exit(1 if bad else 0)")
    subprocess.run([sys.executable, "-c", code], check=True)
