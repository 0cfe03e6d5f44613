"""The paper's three claims on the bundled logs, and that a broken pipeline fails them.

The reproduction (``irmap paper``) is run on the bundled sample logs once per
module; each claim must hold by the margin the report states, and the same
pipeline with a deliberately broken piece passed in (no correction; a sensor
model whose false stops are almost as likely as detections) must report the
claims that piece breaks as not holding.
"""

import contextlib
import dataclasses
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from irmap_gui.cli import main
from irmap_gui.core.corrector import IdentityCorrector
from irmap_gui.device.world import GroundTruth
from irmap_gui.report import paper

ROOT = Path(__file__).resolve().parents[2]
RUN = ROOT / "sample_logs" / "lecture_room.irlog"


@pytest.fixture(scope="module")
def inputs():
    return paper.load_inputs()


@pytest.fixture(scope="module")
def result(inputs):
    # A one-point sweep at the default settings: the sweep's row must equal the main map.
    return paper.reproduce(inputs, sweep=True, sweep_alphas=(0.1,), sweep_r_max_cm=(300.0,))


@pytest.mark.slow
def test_claim1_held_out_error_falls_below_a_third(result, inputs):
    c1 = result.claim(1)
    assert c1.holds, c1.line
    # recomputed here from the held-out stations, not taken from the pipeline
    t = inputs.check_run.table
    raw = t.means_cm - t.distances_cm
    corrected = np.asarray(result.calibration.corrector(t.means_cm / 100.0)) * 100.0 - t.distances_cm
    raw_rms, cor_rms = np.sqrt(np.mean(raw**2)), np.sqrt(np.mean(corrected**2))
    assert c1.measured["raw_rms_cm"] == pytest.approx(raw_rms, rel=1e-9)
    assert c1.measured["corrected_rms_cm"] == pytest.approx(cor_rms, rel=1e-9)
    assert cor_rms < raw_rms * paper.CLAIM1_RMS_FRACTION
    assert np.max(np.abs(corrected)) < np.max(np.abs(raw)) * paper.CLAIM1_MAX_FRACTION
    # the held-out stations lie between the training ones: none was trained on
    assert not set(np.round(t.distances_cm)) & set(np.round(inputs.train_run.table.distances_cm))


@pytest.mark.slow
def test_claim2_bayes_map_beats_direct_by_the_margin(result):
    c2 = result.claim(2)
    assert c2.holds, c2.line
    b, d = result.map("trained", "bayes"), result.map("trained", "direct")
    assert (b.no_return, d.no_return) == ("skip", "skip")  # the mapper's default
    assert b.scores["f1"] - d.scores["f1"] >= paper.CLAIM2_F1_GAIN
    assert b.scores["precision"] - d.scores["precision"] >= paper.CLAIM2_PRECISION_GAIN
    # the speckle is direct mapping's extra occupied cells: it never erases a hit, so its
    # recall and its holes are not worse, and its precision is what suffers
    assert d.scores["recall"] >= b.scores["recall"]
    assert d.scores["surface_free_rate"] <= b.scores["surface_free_rate"]
    # the fixed inverse model, the usual alternative, is not better than the paper's either
    inv = result.map("trained", "inverse")
    assert inv.scores["f1"] <= b.scores["f1"] and inv.f1_exact <= b.f1_exact


def test_report_follows_the_mappers_default_no_return_rule():
    from irmap_gui.core.mapper import MapperSettings

    assert MapperSettings().no_return == paper.DEFAULT_NO_RETURN
    assert paper.ALTERNATIVE_NO_RETURN != paper.DEFAULT_NO_RETURN


@pytest.mark.slow
def test_claim3_cabinet_b(result):
    c3 = result.claim(3)
    assert c3.holds, c3.line
    dm, bm = result.map("trained", "direct"), result.map("trained", "bayes", "skip")
    d, b = dm.cabinet, bm.cabinet
    assert b["wrongly_free"] < d["wrongly_free"]
    assert bm.scores["regions"]["B"]["f1"] >= dm.scores["regions"]["B"]["f1"]
    assert d["face_cells"] > 10  # the run does see the cabinet's face
    # the line states plainly what each no-return rule gives, holding or not
    for rule in ("skip", "pass"):
        said = re.search(rf"with no_return = {rule}, [^;]*?\): (holds|does not hold)", c3.line)
        assert said is not None, c3.line
        assert (said.group(1) == "holds") == c3.measured["by_rule"][rule]["holds"]
    # lost beams read as free space clear the cabinet: the alternative rule does not hold
    assert not c3.measured["by_rule"]["pass"]["holds"]


@pytest.mark.slow
def test_one_point_sweep_reproduces_the_main_map(result):
    (row,) = result.sweep
    b = result.map("trained", "bayes", "skip")
    assert row["f1"] == b.scores["f1"] and row["f1_exact"] == b.f1_exact
    assert row["b_wrongly_free"] == b.cabinet["wrongly_free"]
    assert row["f1_pass"] == result.map("trained", "bayes", "pass").scores["f1"]


@pytest.mark.slow
def test_no_correction_breaks_claim1(inputs):
    ticks = []
    broken = paper.reproduce(inputs, trained_corrector=IdentityCorrector(), sweep=False,
                             keep_maps=False, restarts=1, on_map=lambda done, total: ticks.append((done, total)))
    assert ticks[-1] == (len(broken.maps), len(broken.maps))
    c1 = broken.claim(1)
    assert not c1.holds
    assert c1.line.startswith("Does not hold")
    assert c1.measured["rms_ratio"] == pytest.approx(1.0)


@pytest.mark.slow
def test_uninformative_sensor_model_breaks_claims_2_and_3(inputs):
    # α = 0.95: a false stop at an empty cell is almost as likely as a detection,
    # so every reading says next to nothing about occupancy
    broken = paper.reproduce(inputs, model_changes={"alpha": 0.95}, sweep=False, keep_maps=False,
                             restarts=1)
    assert broken.claim(1).holds  # the corrector is untouched
    assert not broken.claim(2).holds and broken.claim(2).line.startswith("Does not hold")
    assert not broken.claim(3).holds and broken.claim(3).line.startswith("Does not hold")
    assert broken.inputs["model_changes"] == {"alpha": 0.95}


def _with_scores(result, key, **changes):
    """A copy of ``result`` whose map ``key`` has some scores changed (the rest shared)."""
    maps = []
    for m in result.maps:
        if (m.corrector, m.mapping, m.no_return) == key:
            scores = {**m.scores, "regions": {**m.scores["regions"]}}
            for name, value in changes.items():
                if name == "region_b_f1":
                    scores["regions"]["B"] = {**scores["regions"]["B"], "f1": value}
                else:
                    scores[name] = value
            m = dataclasses.replace(m, scores=scores)
        maps.append(m)
    return dataclasses.replace(result, maps=maps)


@pytest.mark.slow
def test_each_part_of_the_margins_can_fail_alone(result):
    b = result.map("trained", "bayes").scores
    direct = ("trained", "direct", "skip")
    # claim 2: a direct map as precise as the Bayesian one, F1 gap unchanged
    c2 = paper.judge(_with_scores(result, direct, precision=b["precision"] - 0.05))[1]
    assert not c2.holds and c2.line.startswith("Does not hold")
    assert c2.measured["gain_f1"] >= paper.CLAIM2_F1_GAIN  # the F1 part still passes
    # claim 2: a direct map within 0.1 in F1, precision gap unchanged
    c2 = paper.judge(_with_scores(result, direct, f1=b["f1"] - 0.05))[1]
    assert not c2.holds and c2.measured["gain_precision"] >= paper.CLAIM2_PRECISION_GAIN
    # claim 3: a direct map that scores region B better, wrongly freed cells unchanged
    c3 = paper.judge(_with_scores(result, direct, region_b_f1=b["regions"]["B"]["f1"] + 0.01))[2]
    assert not c3.holds and c3.line.startswith("Does not hold")
    # the unchanged result still holds them: the changes above are what turned them
    assert all(c.holds for c in paper.judge(result))


def _truth(occupied, observable, free, region_b):
    return GroundTruth(occupied, observable, observable | occupied, free, {"B": region_b},
                       5.0, 0.0, 0.0, "t")


def test_cabinet_scores_against_a_cell_by_cell_count():
    rng = np.random.default_rng(4)
    H, W = 12, 14
    occupied = rng.random((H, W)) < 0.3
    observable = occupied & (rng.random((H, W)) < 0.6)
    free = ~occupied & (rng.random((H, W)) < 0.8)
    cabinet = np.zeros((H, W), bool)
    cabinet[3:8, 4:7] = True
    behind = np.zeros((H, W), bool)
    behind[3:8, 7:10] = True
    prob = rng.choice([0.1, 0.35, 0.5, 0.65, 0.9, np.nan], size=(H, W))
    got = paper.cabinet_scores(prob, _truth(occupied, observable, free, cabinet), cabinet, behind)
    face = recalled = wrong = 0
    for i in range(H):
        for j in range(W):
            if observable[i, j] and cabinet[i, j]:
                face += 1
                near = [prob[a, b] >= 0.65 for a in range(max(i - 1, 0), min(i + 2, H))
                        for b in range(max(j - 1, 0), min(j + 2, W)) if np.isfinite(prob[a, b])]
                recalled += any(near)
            if (cabinet[i, j] or behind[i, j]) and prob[i, j] <= 0.35 and not free[i, j]:
                wrong += 1
    assert face > 0 and wrong > 0
    assert (got["face_cells"], got["face_recalled"], got["wrongly_free"]) == (face, recalled, wrong)


@pytest.mark.slow
def test_behind_band_lies_away_from_the_run(result):
    ys, xs = np.nonzero(result.behind_mask)
    t = result.truth
    band_x = t.x0_cm + xs * t.cell_cm
    b = np.asarray(result.world.regions["B"], float)
    assert band_x.min() >= b[:, 0].max() - 1e-9  # east of B: the robot drove west of it
    assert band_x.max() <= b[:, 0].max() + paper.BEHIND_CM + 1e-9
    assert not (result.behind_mask & result.cabinet_mask).any()


@pytest.mark.slow
def test_report_links_existing_figures_and_states_each_verdict(result, tmp_path):
    md = paper.write_report(tmp_path, result, command="irmap paper --out X")
    text = md.read_text(encoding="utf-8")
    links = re.findall(r"\]\((paper-reproduction/[^)]+\.png)\)", text)
    for needed in ("fig3a_distance", "fig3b_distribution", "fig3c_sigma", "fig6_correction",
                   "fig10_11_12_maps", "cabinet_b", "sweep_alpha_rmax"):
        assert any(needed in link for link in links), needed
    for link in links:
        with Image.open(tmp_path / link) as im:
            assert im.format == "PNG" and im.size[0] > 300
    for c in result.claims:
        assert c.line in text and c.margin in text
    assert "inverse of the paper's published network" in text
    assert "irmap paper --out X" in text
    # the links to the project's documents resolve from a folder outside the checkout too
    docs = re.findall(r"\]\(<?([^)>#]+\.md)[#)>]", text)
    assert {Path(d).name for d in docs} >= {"mapping.md", "evaluation.md", "README.md"}
    assert all((tmp_path / d).is_file() for d in docs), docs


def irmap(*argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def test_cli_names_a_missing_log(tmp_path):
    missing = tmp_path / "nope.irlog"
    code, out, err = irmap("paper", "--run", missing, "--out", tmp_path, "--quiet")
    assert code == 2
    assert str(missing) in err and "Traceback" not in err
    assert not (tmp_path / "paper-reproduction.md").exists()


@pytest.mark.slow
def test_cli_json_verdicts(tmp_path):
    code, out, err = irmap("paper", "--json", "--no-sweep", "--quiet", "--out", tmp_path / "unused",
                           "--worlds", "none", "--no-drift")
    assert code == 0, err
    rep = json.loads(out)
    assert [c["number"] for c in rep["claims"]] == [1, 2, 3, 4]  # 4: bayes >= inverse
    assert all(c["holds"] and c["judged"] and c["world"] == "lecture_room" for c in rep["claims"])
    assert len(rep["maps"]) == 11 and rep["sweep"] == []
    assert not (tmp_path / "unused").exists()  # --json writes no files
    assert rep["inputs"]["deskew"] is False  # as the paper maps


@pytest.mark.slow
def test_cli_deskew_on_judges_the_claims_as_the_app_maps(tmp_path):
    args = ("paper", "--json", "--no-sweep", "--quiet", "--worlds", "none", "--no-drift")
    _, off_out, _ = irmap(*args)
    code, out, err = irmap(*args, "--deskew", "on")
    rep, off = json.loads(out), json.loads(off_out)
    assert rep["inputs"]["deskew"] is True
    assert code == (0 if all(c["holds"] for c in rep["claims"] if c["judged"]) else 1), err
    # the same run mapped otherwise: the maps' scores move
    f1 = {(m["corrector"], m["mapping"], m["no_return"]): m["f1"] for m in rep["maps"]}
    f1_off = {(m["corrector"], m["mapping"], m["no_return"]): m["f1"] for m in off["maps"]}
    assert f1 and f1.keys() == f1_off.keys() and f1 != f1_off


@pytest.mark.slow
def test_cli_refuses_a_run_without_cabinet_b(tmp_path):
    calibration = ROOT / "sample_logs" / "calibration.irlog"  # the rig: no region B
    code, _, err = irmap("paper", "--run", calibration, "--out", tmp_path, "--quiet")
    assert code == 2
    assert str(calibration) in err and "region B" in err and "Traceback" not in err


def test_cli_refuses_bad_restarts(tmp_path):
    code, _, err = irmap("paper", "--restarts", "0", "--out", tmp_path)
    assert code == 2 and "--restarts" in err


@pytest.mark.slow
def test_committed_report_states_the_current_verdicts(result):
    # docs/paper-reproduction.md is generated by `irmap paper --out docs`; if a change to the
    # pipeline turns a verdict, the committed report must be regenerated with it
    text = (ROOT / "docs" / "paper-reproduction.md").read_text(encoding="utf-8")
    for c in result.claims:
        m = re.search(rf"^{c.number}\. \*\*[^*]+\*\* (Holds|Does not hold)", text, re.M)
        assert m is not None, f"claim {c.number} has no verdict line in the committed report"
        assert (m.group(1) == "Holds") == c.holds, (
            f"claim {c.number}: the committed report says {m.group(1)!r}, the pipeline now "
            f"{c.line!r}; regenerate it with `irmap paper --out docs -f`")


def test_bundled_logs_are_package_resources_not_the_repository_layout():
    """bundled_logs finds the logs through irmap_gui.resources, as an installed wheel has them."""
    import inspect

    from irmap_gui import resources
    from irmap_gui.report.paper import experiment

    logs = paper.bundled_logs()
    assert set(logs) == {"run", "calibration", "holdout"}
    for path in logs.values():
        assert path.parent == resources.sample_logs_dir() and path.is_file(), path
    # in a checkout the package data links to the top-level folder the README uses
    assert logs["run"] == RUN.resolve()
    for module in (experiment, resources):
        assert "parents[" not in inspect.getsource(module), module.__name__


def test_sample_logs_found_in_an_installed_layout(tmp_path):
    """A wheel's layout: irmap_gui/_data/sample_logs holds files, no repository around it."""
    import shutil
    import subprocess
    import sys

    from irmap_gui import resources

    pkg = tmp_path / "site" / "irmap_gui"
    (pkg / "_data" / "worlds").mkdir(parents=True)
    (pkg / "_data" / "sample_logs").mkdir()
    (pkg / "__init__.py").write_text("")
    shutil.copy(resources.__file__, pkg / "resources.py")
    (pkg / "_data" / "worlds" / "lecture_room.json").write_text("{}")
    (pkg / "_data" / "sample_logs" / "lecture_room.irlog").write_text("#irlog 1 {}\n")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import irmap_gui.resources as r; "
            "print(r.sample_log_path('lecture_room.irlog'))")
    out = subprocess.run([sys.executable, "-I", "-c", code, str(tmp_path / "site")],
                         capture_output=True, text=True, check=True).stdout.strip()
    assert Path(out) == (pkg / "_data" / "sample_logs" / "lecture_room.irlog").resolve()
