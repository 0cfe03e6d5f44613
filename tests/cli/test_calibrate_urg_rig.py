"""A URG-04LX calibrated on the virtual rig, headless: ``irmap simulate --sensor urg-04lx
--calibration`` records the runs, ``irmap calibrate`` fits them and scores a held-out run."""

import contextlib
import io
import json

import numpy as np

from irmap_gui.cli import main
from irmap_gui.core.calibration import Calibration
from irmap_gui.device.range_error import URG_04LX_ERROR, simulated_nonlinearity


def irmap(*argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def _record(path, stations, seed):
    code, _, err = irmap("simulate", "--world", "calibration_rig", "--sensor", "urg-04lx", "--log", path,
                         "--calibration", stations, "--per-station", 20, "--seed", seed, "--quiet")
    assert code == 0, err


def test_a_urg_calibrated_on_the_rig_beats_its_raw_readings_on_held_out_stations(tmp_path):
    train, held = tmp_path / "train.irlog", tmp_path / "held.irlog"
    _record(train, "20:560:40", 1)
    _record(held, "40:520:40", 2)  # other distances, other noise: never trained on
    out = tmp_path / "urg.json"
    code, stdout, err = irmap("calibrate", train, "-o", out, "--check", held, "--sensor", "urg-04lx",
                              "--restarts", 3, "--json")
    assert code == 0, err
    r = json.loads(stdout)
    assert r["sensor"] == "urg-04lx" and "paper_corrector_training" not in r
    assert r["sigma_profile"] == [1e-05, 0.004, 1.0] and r["sigma_profile_range_cm"] == [20.0, 540.0]
    assert 0.0 < r["sigma_profile_max_diff_cm"] < 3.0  # 20 readings a station: eq. 1 only roughly
    assert r["training_stations"]["stations"] == 14 and r["check"]["stations"]["stations"] == 13
    check = r["check"]
    # the raw readings carry the URG's own range error (RMS 1.5 cm over the range) ...
    assert check["raw_rms_cm"] > 1.0
    # ... which the trained corrector removes at distances it never saw
    assert check["corrected_rms_cm"] < 0.7 * check["raw_rms_cm"], check
    cal = Calibration.load(out)
    d = np.array([100.0, 300.0, 500.0])
    reading = np.asarray(URG_04LX_ERROR.inverse_m(d / 100.0)) * 100.0
    assert np.all(np.abs(cal.corrector.correct_cm(reading) - d) < 1.5)


def test_each_profile_has_its_simulated_range_error():
    from irmap_gui.core.corrector import PAPER_CORRECTOR
    from irmap_gui.core.sensors import load_sensor
    from irmap_gui.core.spec import PB9_01

    assert simulated_nonlinearity(PB9_01) is PAPER_CORRECTOR
    assert simulated_nonlinearity(load_sensor("urg-04lx")) is URG_04LX_ERROR
    lms = simulated_nonlinearity(load_sensor("lms200"))
    np.testing.assert_allclose(lms.inverse_m(np.array([1.0, 5.0])), [1.0, 5.0])
    # within the URG-04LX's stated accuracy: 1 cm to 1 m, 1 % beyond
    d = np.arange(2.0, 560.01, 0.5)
    assert np.all(np.abs(URG_04LX_ERROR.error_cm(d)) <= np.maximum(1.0, 0.01 * d) + 1e-9)
