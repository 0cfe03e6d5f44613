"""``irmap calibrate`` on the bundled calibration runs and on bad input."""

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from irmap_gui.cli import main
from irmap_gui.core.calibration import Calibration
from irmap_gui.core.spec import SIGMA_PAPER, sigma_cm

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "sample_logs" / "calibration.irlog"
HOLDOUT = ROOT / "sample_logs" / "calibration_holdout.irlog"

#: Largest |sigma_fitted(d) - sigma_paper(d)| allowed over 10-300 cm. The std of
#: 200 readings is known to about 5 % (1/sqrt(2*199)), i.e. ±0.46 cm at 300 cm
#: for one station; the fitted curve pools 30 stations, to about ±0.15 cm.
SIGMA_TOLERANCE_CM = 0.3


def irmap(*argv):
    """Run the CLI in-process; returns (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def sample_result(tmp_path_factory):
    # the bundled runs are part of the repository: their absence is a failure
    assert SAMPLE.is_file(), f"missing bundled calibration run {SAMPLE}"
    assert HOLDOUT.is_file(), f"missing bundled held-out run {HOLDOUT}"
    tmp = tmp_path_factory.mktemp("calibrate")
    out = tmp / "calibration.json"
    code, stdout, stderr = irmap("calibrate", SAMPLE, "-o", out, "--check", HOLDOUT,
                                 "--report", tmp / "figs", "--json")
    assert code == 0, stderr
    return json.loads(stdout), out, tmp / "figs"


@pytest.mark.slow
def test_sigma_coefficients_close_to_the_generating_ones(sample_result):
    r, _, _ = sample_result
    d = np.linspace(10.0, 300.0, 291)
    diff = np.abs(sigma_cm(d, r["sigma_coeffs"]) - sigma_cm(d, SIGMA_PAPER))
    assert diff.max() < SIGMA_TOLERANCE_CM
    assert r["sigma_max_diff_cm"] == pytest.approx(diff.max())
    assert r["sigma_paper"] == list(SIGMA_PAPER)


@pytest.mark.slow
def test_corrector_quality_on_training_and_held_out_runs(sample_result):
    r, _, _ = sample_result
    train, held = r["errors_training"], r["check"]
    assert r["training"]["converged"] is True
    assert train["n_stations"] == 30 and held["n_stations"] == 29
    assert 7.0 < train["raw_rms_cm"] < 11.0  # the raw readings: about 9 cm
    assert 7.0 < held["raw_rms_cm"] < 11.0
    assert train["corrected_rms_cm"] < 1.0
    assert held["corrected_rms_cm"] < 1.0
    assert held["sigma_rms_cm"] < 0.5
    print(f"\nsample runs: raw RMS {train['raw_rms_cm']:.2f} / {held['raw_rms_cm']:.2f} cm, "
          f"corrected {train['corrected_rms_cm']:.2f} / {held['corrected_rms_cm']:.2f} cm, "
          f"sigma coeffs {r['sigma_coeffs']}, training {r['training']['seconds']:.2f} s")


@pytest.mark.slow
def test_the_held_out_distances_are_the_bundled_ones(sample_result):
    r, out, _ = sample_result
    cal = Calibration.load(out)
    held = cal.holdout_table()
    np.testing.assert_array_equal(held.distances_cm, np.arange(15.0, 300.0, 10.0))
    np.testing.assert_array_equal(cal.table.distances_cm, np.arange(10.0, 301.0, 10.0))
    assert cal.table.counts.tolist() == [200] * 30


@pytest.mark.slow
def test_calibration_file_holds_what_was_printed(sample_result):
    r, out, _ = sample_result
    cal = Calibration.load(out)
    assert list(cal.sigma_coeffs) == r["sigma_coeffs"]
    assert cal.meta["source_log"] == str(SAMPLE)
    assert cal.meta["training"]["converged"] is True
    corrected = cal.corrector.correct_cm(cal.table.means_cm)
    rms = float(np.sqrt(np.mean((corrected - cal.table.distances_cm) ** 2)))
    assert rms == pytest.approx(r["errors_training"]["corrected_rms_cm"])


@pytest.mark.slow
def test_report_writes_the_figures(sample_result):
    r, _, figs = sample_result
    names = sorted(Path(f).name for f in r["figures"])
    assert names == ["corrector_curves.png", "fig3a_distance.png", "fig3b_distribution.png",
                     "fig3c_sigma.png", "fig6_correction.png", "training_loss.png"]
    for f in r["figures"]:
        with Image.open(f) as im:
            im.verify()
        with Image.open(f) as im:
            assert im.format == "PNG" and im.width >= 600 and im.height >= 400
            # a drawn figure, not a blank canvas
            assert len(np.unique(np.asarray(im.convert("L")))) > 20


@pytest.mark.slow
def test_figures_drawn_again_from_the_file(sample_result, tmp_path):
    _, out, _ = sample_result
    code, stdout, stderr = irmap("calibrate", out, "--report", tmp_path / "again")
    assert code == 0, stderr
    assert "fig6_correction.png" in stdout
    assert (tmp_path / "again" / "fig3b_distribution.png").is_file()


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    """A short run recorded with the virtual rig through the real protocol and LogWriter."""
    from irmap_gui.commands.simulate import record_calibration_run
    from irmap_gui.device.world import World

    path = tmp_path_factory.mktemp("small") / "small.irlog"
    record_calibration_run(path, World.load("calibration_rig"),
                           [20.0, 50.0, 80.0, 110.0, 140.0, 170.0, 200.0, 230.0], per_station=40,
                           seed=9)
    return path


def test_text_output_shows_the_paper_beside_the_fit(small_log, tmp_path):
    code, stdout, stderr = irmap("calibrate", small_log, "-o", tmp_path / "c.json", "--quiet")
    assert code == 0, stderr
    assert "paper      0.000100   -0.00170   0.7544" in stdout
    assert "fitted" in stdout and "training stations (8)" in stdout
    assert f"wrote {tmp_path / 'c.json'}" in stdout
    assert stderr == ""  # --quiet


def test_beams_central_and_a_list(small_log, tmp_path):
    code, stdout, stderr = irmap("calibrate", small_log, "-o", tmp_path / "c.json",
                                 "--beams", "central", "--json")
    assert code == 0, stderr
    r = json.loads(stdout)
    assert r["beams"] == [44, 45, 46]
    assert Calibration.load(tmp_path / "c.json").meta["beams"] == [44, 45, 46]
    code, _, stderr = irmap("calibrate", small_log, "-o", tmp_path / "d.json", "--beams", "91")
    assert code == 2 and "--beams '91'" in stderr


def test_not_converging_writes_nothing_unless_forced(small_log, tmp_path):
    out = tmp_path / "c.json"
    code, _, stderr = irmap("calibrate", small_log, "-o", out, "--max-iter", "2",
                            "--restarts", "2", "--quiet")
    assert code == 2
    assert "did not converge" in stderr and "--force" in stderr
    assert stderr.count("\n") == 1 and "Traceback" not in stderr
    assert not out.exists()
    code, _, stderr = irmap("calibrate", small_log, "-o", out, "--max-iter", "2",
                            "--restarts", "2", "--quiet", "--force")
    assert code == 0, stderr
    assert Calibration.load(out).meta["training"]["converged"] is False


def test_existing_output_is_kept_without_overwrite(small_log, tmp_path):
    out = tmp_path / "c.json"
    out.write_text("precious")
    code, _, stderr = irmap("calibrate", small_log, "-o", out, "--quiet")
    assert code == 2 and "already exists" in stderr and "--overwrite" in stderr
    assert out.read_text() == "precious"
    code, _, stderr = irmap("calibrate", small_log, "-o", out, "--quiet", "--overwrite")
    assert code == 0, stderr
    assert Calibration.load(out)


def test_truncated_log_keeps_the_whole_stations(small_log, tmp_path):
    data = small_log.read_bytes()
    cut = tmp_path / "cut.irlog"
    cut.write_bytes(data[: int(len(data) * 0.8)])  # torn mid-station, mid-line
    code, stdout, stderr = irmap("calibrate", cut, "-o", tmp_path / "c.json", "--quiet")
    assert code == 0, stderr
    assert "warning:" in stdout and "left out" in stdout
    cal = Calibration.load(tmp_path / "c.json")
    assert 5 <= len(cal.table) < 8
    np.testing.assert_array_equal(cal.table.distances_cm, [20.0, 50.0, 80.0, 110.0, 140.0,
                                                           170.0][: len(cal.table)])


def test_too_few_stations(small_log, tmp_path):
    data = small_log.read_bytes()
    cut = tmp_path / "cut.irlog"
    cut.write_bytes(data[: int(len(data) * 0.4)])
    code, _, stderr = irmap("calibrate", cut, "-o", tmp_path / "c.json", "--quiet")
    assert code == 2
    assert "too few stations for the fit" in stderr and "record more stations" in stderr


@pytest.mark.parametrize("make,match", [
    (lambda p: None, "no such log file"),
    (lambda p: p.write_bytes(b"\x00\x01garbage\xff" * 50), "irlog"),
])
def test_bad_log_files(tmp_path, make, match):
    log = tmp_path / "x.irlog"
    make(log)
    code, _, stderr = irmap("calibrate", log, "-o", tmp_path / "c.json", "--quiet")
    assert code == 2 and match in stderr
    assert stderr.startswith("irmap calibrate: error:") and stderr.count("\n") == 1


def test_a_log_without_a_calibration_run(tmp_path):
    from irmap_gui.commands.simulate import record_path_run
    from irmap_gui.device.world import World

    log = tmp_path / "path.irlog"
    record_path_run(log, World.load("lecture_room"), scans=5, seed=1)
    code, _, stderr = irmap("calibrate", log, "-o", tmp_path / "c.json", "--quiet")
    assert code == 2
    assert "no calibration run in this log (no calibration_begin event)" in stderr


def test_calibration_file_arguments(tmp_path, small_log):
    code, _, _ = irmap("calibrate", small_log, "-o", tmp_path / "c.json", "--quiet")
    assert code == 0
    code, _, stderr = irmap("calibrate", tmp_path / "c.json")
    assert code == 2 and "--report DIR" in stderr
    code, _, stderr = irmap("calibrate", small_log, "--quiet")
    assert code == 2 and "-o/--output" in stderr


def test_station_option_picks_the_distribution(small_log, tmp_path):
    out = tmp_path / "c.json"
    code, _, stderr = irmap("calibrate", small_log, "-o", out, "--quiet", "--report",
                            tmp_path / "a", "--station", "55")
    assert code == 0, stderr
    from irmap_gui.report.calibration_figures import distribution_station

    cal = Calibration.load(out)
    assert cal.table.distances_cm[distribution_station(cal.table, cal.readings_cm, 55.0)] == 50.0
    assert (tmp_path / "a" / "fig3b_distribution.png").is_file()


def test_figures_of_awkward_inputs(tmp_path):
    """Degenerate data still gives a figure, not a traceback."""
    from irmap_gui.core.calibration import CalibrationTable
    from irmap_gui.core.corrector import PAPER_CORRECTOR
    from irmap_gui.report import calibration_figures as cf

    cf.plot_distribution(tmp_path / "nan.png", [np.nan] * 5, 100.0)
    cf.plot_distribution(tmp_path / "const.png", [100.0] * 5, 100.0)  # std 0
    cf.plot_training(tmp_path / "empty.png", [], goal_mse=2.5e-5)
    t = CalibrationTable([10.0, 20.0, 30.0], [9.0, 21.0, 30.0], [0.7, 0.8, 0.8], [5, 5, 5])
    cf.plot_correction(tmp_path / "fig6.png", t, PAPER_CORRECTOR)
    cf.plot_sigma(tmp_path / "fig3c.png", t, (0.0, 0.005, 0.7), paper=None)
    for name in ("nan", "const", "empty", "fig6", "fig3c"):
        with Image.open(tmp_path / f"{name}.png") as im:
            assert im.format == "PNG"


def test_goal_option(small_log, tmp_path):
    out = tmp_path / "c.json"
    code, stdout, stderr = irmap("calibrate", small_log, "-o", out, "--goal", "1e-4", "--json")
    assert code == 0, stderr
    r = json.loads(stdout)
    assert r["training"]["goal_mse_m2"] == 1e-4
    assert r["training"]["mse_m2"] <= 1e-4
    assert Calibration.load(out).meta["training"]["goal_mse_m2"] == 1e-4
    code, _, stderr = irmap("calibrate", small_log, "-o", tmp_path / "d.json", "--goal", "nan")
    assert code == 2 and "--goal" in stderr


def test_same_log_and_seed_give_the_same_file(small_log, tmp_path):
    for name in ("a.json", "b.json"):
        code, _, stderr = irmap("calibrate", small_log, "-o", tmp_path / name, "--quiet", "--seed", "5")
        assert code == 0, stderr
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    for d in (a, b):
        d["meta"].pop("created")
        d["meta"]["training"].pop("seconds")
    assert a == b


def test_plan_of_a_sensor_profile():
    code, out, err = irmap("calibrate", "--plan", "--sensor", "urg-04lx", "--json")
    assert code == 0, err
    urg = json.loads(out)
    assert urg["sensor"] == "urg-04lx" and urg["centre_beam"] == 340 and urg["beams"] == "centre"
    assert urg["stations_cm"] == [float(d) for d in range(20, 561, 20)] and urg["step_cm"] == 20.0
    code, out, err = irmap("calibrate", "--plan", "--json")  # the PB9-01: the paper's plan
    pb9 = json.loads(out)
    assert pb9["stations_cm"] == [float(d) for d in range(10, 301, 10)] and pb9["centre_beam"] == 45
    assert pb9["scans_per_station"] == 200 and pb9["scanning_s"] == 960.0
    code, out, err = irmap("calibrate", "--plan", "--sensor", "urg-04lx")
    assert code == 0 and "28 stations, 20-560 cm every 20 cm" in out and "centre beam 340 of 682" in out
    code, out, err = irmap("calibrate", "--plan", "x.irlog")
    assert code != 0 and "takes no LOG" in err
    code, out, err = irmap("calibrate")
    assert code != 0 and "LOG is required" in err
