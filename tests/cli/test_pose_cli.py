"""--pose in replay/evaluate/paper; evaluate's trajectory errors against the true poses."""

import json
import shutil

import pytest

from irmap_gui.cli import main


@pytest.fixture(scope="module")
def drift_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("pose") / "drift.irlog"
    assert main(["simulate", "--log", str(path), "--scans", "200", "--seed", "7", "--quiet",
                 "--odom-scale", "0.02", "--odom-drift", "1"]) == 0
    assert path.with_name("drift.truth.npz").is_file()
    return path


def _evaluate(capsys, *argv):
    assert main(["evaluate", *map(str, argv), "--json", "--quiet"]) == 0
    return json.loads(capsys.readouterr().out)


def test_trajectory_errors_null_without_true_poses(drift_log, tmp_path, capsys):
    bare = tmp_path / "bare.irlog"
    shutil.copy(drift_log, bare)  # no bare.truth.npz beside it
    rep = _evaluate(capsys, bare, "--mapping", "bayes,direct")
    assert rep["true_poses"] is None and rep["odometry"] is True
    for r in rep["results"]:
        assert r["ape_rmse_cm"] is None and r["rpe_percent"] is None
        assert r["pose"] == "odometry" and r["settings"]["pose"] == "auto"


def test_match_beats_drifting_odometry(drift_log, capsys):
    odo = _evaluate(capsys, drift_log, "--pose", "odometry")
    assert odo["true_poses"].endswith("drift.truth.npz")
    match = _evaluate(capsys, drift_log, "--pose", "match")
    a, b = odo["results"][0], match["results"][0]
    assert a["pose"] == "odometry" and b["pose"] == "match"
    for r in (a, b):
        assert isinstance(r["ape_rmse_cm"], float) and isinstance(r["rpe_percent"], float)
    assert b["ape_rmse_cm"] < 0.6 * a["ape_rmse_cm"]
    assert b["f1"] > a["f1"]
    st = b["pose_stats"]  # the motion filter matches about every other scan
    assert st["matched"] > 50 and st["matched"] + st["skipped"] > 150


def test_no_odometry_auto_matches(drift_log, tmp_path, capsys):
    bare = tmp_path / "noodo.irlog"
    bare.write_text("".join(line for line in drift_log.read_text().splitlines(keepends=True)
                            if "$ODO" not in line))
    shutil.copy(drift_log.with_name("drift.truth.npz"), tmp_path / "noodo.truth.npz")
    rep = _evaluate(capsys, bare)
    assert rep["odometry"] is False and rep["scans"] == 200
    r = rep["results"][0]
    assert r["pose"] == "match" and isinstance(r["ape_rmse_cm"], float)
    assert r["pose_stats"]["scans"] == 200 and r["pose_stats"]["matched"] > 100
    assert main(["evaluate", str(bare), "--pose", "odometry", "--json", "--quiet"]) != 0
    assert "no scans with odometry poses" in capsys.readouterr().err


def test_replay_json_reports_pose(drift_log, capsys):
    assert main(["replay", str(drift_log), "--scans", "60", "--pose", "match", "--json", "--quiet"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["pose"] == "match"
    st = rep["pose_stats"]
    assert st["scans"] == 60 and st["matched"] + st["skipped"] + sum(st["fallbacks"].values()) == 60
    assert 0 < st["mean_score"] <= 1


@pytest.mark.parametrize("command", ["replay", "evaluate", "paper"])
def test_pose_option_is_validated(command, capsys):
    argv = [command] + ([] if command == "paper" else ["x.irlog"]) + ["--pose", "gps"]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--pose" in err and "'gps' is not one of auto, odometry, match, slam" in err


def test_session_keeps_both_trajectories_and_exports_them(drift_log, tmp_path, capsys):
    from irmap_gui.store.session import load_session

    old = tmp_path / "odo.irmap"
    new = tmp_path / "match.irmap"
    assert main(["replay", str(drift_log), "--scans", "80", "--session", str(old), "--quiet"]) == 0
    assert main(["replay", str(drift_log), "--scans", "80", "--pose", "match", "--session", str(new),
                 "--quiet"]) == 0
    capsys.readouterr()
    s_old, s_new = load_session(old), load_session(new)
    assert s_old.corrected_trajectory is None  # as before: the map is the odometry's
    assert s_new.trajectory.shape == s_new.corrected_trajectory.shape == (80, 4)
    assert s_new.trajectory[:, 0].tolist() == s_new.corrected_trajectory[:, 0].tolist()
    assert (s_new.trajectory == s_old.trajectory).all()  # the odometry as logged
    assert not (s_new.corrected_trajectory == s_new.trajectory).all()
    out = tmp_path / "csv"
    assert main(["export", str(new), "--csv", str(out), "--quiet"]) == 0
    lines = (out / "trajectory_corrected.csv").read_text().splitlines()
    assert lines[0] == "t_s,x_cm,y_cm,theta_rad" and len(lines) == 81
    assert main(["export", str(old), "--csv", str(tmp_path / "csv_old"), "--quiet"]) == 0
    assert not (tmp_path / "csv_old" / "trajectory_corrected.csv").exists()
