"""``irmap paper`` beyond the lecture room: the claims judged per world and under drift.

Small configurations only (a few dozen scans of a simulated run); the full
report is ``irmap paper --out docs -f``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
from types import SimpleNamespace

import numpy as np
import pytest

from irmap_gui.commands.paper import _simulator
from irmap_gui.core.corrector import PAPER_CORRECTOR
from irmap_gui.core.spec import PB9_01
from irmap_gui.report.paper import exit_claims_hold, reproduce_worlds
from irmap_gui.report.paper.markdown_worlds import summary_line, worlds_markdown
from irmap_gui.report.paper.plan import WorldsPlan
from irmap_gui.report.paper.verdicts import claim_bayes_inverse, claim_not_judged
from irmap_gui.report.paper.worlds import glossy_masks, range_errors

SCANS = 60


def _map(f1, precision=0.9, recall=0.9, holes=0.1):
    return SimpleNamespace(scores={"f1": f1, "precision": precision, "recall": recall,
                                   "surface_free_rate": holes})


def _lecture(bayes_f1=0.99, inverse_f1=0.98):
    """A stand-in for reproduce()'s result: the published network as the trained corrector."""
    maps = {"bayes": _map(bayes_f1), "inverse": _map(inverse_f1)}
    cal = SimpleNamespace(corrector=PAPER_CORRECTOR, apply_to=lambda spec: spec)
    return SimpleNamespace(calibration=cal, claims=[],
                           inputs={"trained_corrector": "trained", "world": "lecture_room"},
                           map=lambda corrector, mapping: maps[mapping])


def test_bayes_against_inverse_fails_when_inverse_scores_higher():
    c = claim_bayes_inverse(_map(0.80), _map(0.83, precision=0.95))
    assert c.judged and c.holds is False and c.line.startswith("Does not hold")
    assert c.measured["gain_f1"] == pytest.approx(-0.03)
    assert claim_bayes_inverse(_map(0.83), _map(0.83)).holds  # "at least as good"


def test_exit_status_counts_judged_claims_only():
    ok = dataclasses.replace(claim_bayes_inverse(_map(0.9), _map(0.8)), world="a")
    bad = dataclasses.replace(claim_bayes_inverse(_map(0.8), _map(0.9)), world="b")
    skipped = claim_not_judged(3, "glossy", "the world has no glossy surface")
    assert skipped.holds is None and not skipped.judged
    assert exit_claims_hold([ok, skipped])
    assert not exit_claims_hold([ok, bad, skipped])
    line = summary_line([ok, bad, skipped])
    assert "1 of 2 judged claims hold" in line and "`b`" in line and "1 not judged" in line


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    simulate = _simulator(tmp_path_factory.mktemp("runs"))
    plan = WorldsPlan(worlds=("corridor_doors", "cluttered_lab"), scans=SCANS, drift=False)
    return reproduce_worlds(_lecture(inverse_f1=0.995), simulate, plan, spec=PB9_01)


def test_each_world_is_judged_with_its_world_pose_and_drift(small):
    claims = small.claims()
    assert [(c.world, c.number) for c in claims] == [("lecture_room", 4)] + [
        (w, n) for w in ("corridor_doors", "cluttered_lab") for n in (1, 2, 3, 4)]
    for c in claims:
        assert (c.pose, c.odom_scale, c.odom_drift_deg_per_m) == ("odometry", 0.0, 0.0)
    by = {(c.world, c.number): c for c in claims}
    # claim 3 only where the world has glossy surfaces
    assert by[("corridor_doors", 3)].judged and isinstance(by[("corridor_doors", 3)].holds, bool)
    assert not by[("cluttered_lab", 3)].judged and by[("cluttered_lab", 3)].holds is None
    # the stand-in's inverse model beats its bayes: reported as failing, and the exit says so
    assert by[("lecture_room", 4)].holds is False
    assert not exit_claims_hold(claims)
    # the published network undoes the virtual scanner's nonlinearity on every world's run
    for w in ("corridor_doors", "cluttered_lab"):
        c1 = by[(w, 1)]
        assert c1.holds and c1.measured["n_bins"] >= 10, c1.line
        assert c1.measured["raw_rms_cm"] > 5.0 > c1.measured["corrected_rms_cm"]
    summary = json.loads(json.dumps(small.summary()))
    assert [r["world"] for r in summary["worlds"]] == ["corridor_doors", "cluttered_lab"]
    assert all(r["scans"] <= SCANS for r in summary["worlds"])


def test_worlds_section_states_every_verdict(small):
    res = SimpleNamespace(worlds=small, claims=[])
    text = "\n".join(worlds_markdown(res, "paper-reproduction"))
    for c in small.claims():
        if c.world != "lecture_room":
            assert c.line in text
    assert "| `corridor_doors` |" in text and "not judged" in text and "**fails**" in text


def test_world_figures_are_drawn(small, tmp_path):
    from PIL import Image

    from irmap_gui.report.paper.markdown_worlds import write_world_figures

    write_world_figures(tmp_path, SimpleNamespace(worlds=small))
    for name in ("corridor_doors", "cluttered_lab"):
        with Image.open(tmp_path / f"world_{name}.png") as im:
            assert im.format == "PNG" and im.size[0] > 600
    assert not (tmp_path / "drift_maps.png").exists()  # no drift runs in this plan


def test_range_error_of_exact_readings_is_zero():
    from irmap_gui.device.world import World, beam_directions, cast_rays, sensor_pose
    from irmap_gui.core.scan import Pose

    world = World.load("cluttered_lab")
    sp = world.start_pose
    poses = np.array([[sp.x_cm, sp.y_cm, sp.theta_rad]] * 40)
    x, y, h = sensor_pose(Pose(*poses[0]), PB9_01)
    true = cast_rays(np.array([x, y]), beam_directions(h, PB9_01), world.segments).distance_cm
    raw = np.asarray(PAPER_CORRECTOR.inverse_m(true / 100.0)) * 100.0  # the scanner's nonlinearity
    ranges = np.where(true <= PB9_01.max_range_cm, raw, np.nan)[None, :].repeat(40, axis=0)
    e = range_errors(ranges, poses, world, PB9_01, PAPER_CORRECTOR)
    assert e["n_readings"] > 0 and e["raw_rms_cm"] > 1.0
    assert e["corrected_rms_cm"] < 0.05


def test_glossy_masks_only_where_there_is_gloss(small):
    run = {r.world: r for r in small.worlds}
    assert glossy_masks(run["cluttered_lab"].world_obj, run["cluttered_lab"].truth) is None
    face, near = glossy_masks(run["corridor_doors"].world_obj, run["corridor_doors"].truth)
    assert face.any() and near.any() and not (face & near).any()


@pytest.mark.slow
def test_drift_section_judges_match_on_drifting_odometry(tmp_path):
    simulate = _simulator(tmp_path)
    plan = WorldsPlan(worlds=(), scans=SCANS, drift=True,
                      drift_levels=(("2 %, 1 °/m", 0.02, 1.0),), drift_poses=("odometry", "match"))
    got = reproduce_worlds(_lecture(), simulate, plan, spec=PB9_01)
    assert [(r.pose, r.odom_scale) for r in got.drift] == [("odometry", 0.02), ("match", 0.02)]
    j = got.drift_judged
    assert j is got.drift[1]
    assert [(c.world, c.pose, c.odom_scale, c.odom_drift_deg_per_m) for c in j.claims] == [
        ("lecture_room", "match", 0.02, 1.0)] * 4
    # so short a run does not reach cabinet B: claim 3 is shown, not judged
    assert not j.claims[2].judged and "cabinet B" in j.claims[2].line
    assert [r.pose for r in got.loop] == ["odometry", "match"]
    assert all(r.trajectory["ape_rmse_cm"] is not None for r in got.drift + got.loop)


def _fake_reproduce(bayes_f1, inverse_f1):
    """``reproduce`` replaced by a lecture-room result with chosen F1s (no training, no maps)."""
    from irmap_gui.report.paper import MapRun, PaperResult

    def scores(f1):
        return {"f1": f1, "precision": 0.9, "recall": 0.9, "free_accuracy": 0.9,
                "coverage": 0.9, "surface_free_rate": 0.1}

    def reproduce(inputs, **kwargs):
        lecture = _lecture()
        return PaperResult(
            calibration=lecture.calibration, holdout_table=None, errors={}, errors_training={},
            training={}, sigma_coeffs=(0.0, 0.0, 0.0),
            maps=[MapRun("trained", "bayes", "skip", scores(bayes_f1), bayes_f1, {}),
                  MapRun("trained", "inverse", "skip", scores(inverse_f1), inverse_f1, {})],
            sweep=[], claims=[], poses=np.zeros((0, 3)), truth=None, cabinet_mask=None,
            behind_mask=None, grid_frame={}, settings={}, inputs=lecture.inputs)

    return reproduce


def _cli(monkeypatch, bayes_f1, inverse_f1, *argv):
    from irmap_gui.cli import main
    from irmap_gui.report import paper

    monkeypatch.setattr(paper, "load_inputs", lambda *a, **k: None)
    monkeypatch.setattr(paper, "reproduce", _fake_reproduce(bayes_f1, inverse_f1))
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["paper", "--json", *argv])
    return code, json.loads(out.getvalue()) if out.getvalue() else None, err.getvalue()


def test_cli_exit_status_is_1_when_a_judged_claim_fails(monkeypatch):
    code, rep, err = _cli(monkeypatch, 0.99, 0.98, "--worlds", "none", "--no-drift")
    assert code == 0, err
    assert [(c["world"], c["number"], c["holds"]) for c in rep["claims"]] == [
        ("lecture_room", 4, True)]
    code, rep, err = _cli(monkeypatch, 0.97, 0.98, "--worlds", "none", "--no-drift")
    assert code == 1 and rep["claims"][0]["holds"] is False


def test_cli_judges_each_world_and_tags_its_claims(monkeypatch):
    code, rep, err = _cli(monkeypatch, 0.99, 0.98, "--worlds", "cluttered_lab", "--scans",
                          str(SCANS), "--no-drift")
    claims = rep["claims"]
    assert [c["world"] for c in claims] == ["lecture_room"] + ["cluttered_lab"] * 4
    for c in claims:
        assert {"world", "pose", "odom_scale", "odom_drift_deg_per_m", "judged"} <= set(c)
    assert [c["judged"] for c in claims[1:]] == [True, True, False, True]
    failing = [c for c in claims if c["judged"] and not c["holds"]]
    assert code == (1 if failing else 0), err
    assert [r["world"] for r in rep["worlds"]] == ["cluttered_lab"] and rep["drift"] == []


@pytest.mark.parametrize("argv, said", [
    (["--worlds", "nowhere"], "unknown world 'nowhere'"),
    (["--worlds", "calibration_rig"], "no path"),
    (["--scans", "3"], "--scans"),
])
def test_cli_refuses_bad_world_options_before_running(argv, said):
    from irmap_gui.cli import main

    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main(["paper", "--json", *argv])
    assert code == 2 and said in err.getvalue() and "Traceback" not in err.getvalue()
