"""Levenberg–Marquardt training of the corrector (irmap_gui.core.training)."""

import subprocess
import sys
import threading

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from irmap_gui.core import training
from irmap_gui.core.corrector import N_PARAMS, PAPER_CORRECTOR, Corrector
from irmap_gui.core.spec import sigma_cm
from irmap_gui.core.training import GOAL_MSE_M2, TrainingCancelled, train_corrector
from irmap_gui.errors import UserError


def station_means_cm(true_cm, rng, n=200):
    """Means of ``n`` readings per station from the paper's model.

    A true distance d reads ``PAPER_CORRECTOR.inverse_m(d/100)*100`` plus
    Gaussian noise of eq. 1's sigma at that reading.
    """
    true_cm = np.asarray(true_cm, dtype=float)
    raw = PAPER_CORRECTOR.inverse_m(true_cm / 100.0) * 100.0
    readings = raw[:, None] + rng.normal(size=(true_cm.size, n)) * sigma_cm(raw)[:, None]
    return readings.mean(axis=1)


TRAIN_CM = np.arange(10.0, 301.0, 10.0)
HELD_CM = np.arange(15.0, 300.0, 10.0)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(2026)
    return station_means_cm(TRAIN_CM, rng), station_means_cm(HELD_CM, rng)


@pytest.fixture(scope="module")
def trained(data):
    means, _ = data
    return train_corrector(means / 100.0, TRAIN_CM / 100.0, seed=0)


def rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def test_analytic_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    p = rng.normal(size=N_PARAMS)
    xn = np.linspace(-1, 1, 7)
    J = training._jacobian(p, xn)
    num = np.array([approx_fprime(p, lambda q, i=i: training._forward(q, xn)[2][i], 1e-7)
                    for i in range(xn.size)])
    np.testing.assert_allclose(J, num, atol=2e-6)


def test_folded_scaling_gives_a_metre_corrector():
    rng = np.random.default_rng(3)
    p = rng.normal(size=N_PARAMS)
    x = np.linspace(0.07, 3.0, 11)
    x_mid, x_half, y_mid, y_half = 1.5, 1.4, 1.55, 1.45
    net = training._fold_scaling(p, x_mid, x_half, y_mid, y_half)
    expected = training._forward(p, (x - x_mid) / x_half)[2] * y_half + y_mid
    np.testing.assert_allclose(net(x), expected, atol=1e-12)
    assert isinstance(net, Corrector)


def test_trained_corrector_meets_the_quality_goals(trained, data):
    means, held = data
    assert trained.converged, trained.message
    assert trained.mse <= GOAL_MSE_M2
    assert trained.rms_m == pytest.approx(np.sqrt(trained.mse))
    # training stations: the paper's goal (RMS 5 mm); the raw readings are ~9 cm off
    assert rms(trained.corrector.correct_cm(means) - TRAIN_CM) < 0.5 + 1e-6
    assert 7.0 < rms(means - TRAIN_CM) < 11.0
    # stations training never saw
    assert rms(trained.corrector.correct_cm(held) - HELD_CM) < 1.0
    assert rms(held - HELD_CM) > 7.0
    # it is a usable corrector: increasing over the range, metres in and out
    x = np.linspace(means.min(), means.max(), 1000) / 100
    assert np.all(np.diff(trained.corrector(x)) > 0)
    # and over the whole working range, so it can be inverted
    back = trained.corrector.inverse_m(trained.corrector(np.array([0.1, 1.5, 3.0])))
    np.testing.assert_allclose(back, [0.1, 1.5, 3.0], atol=1e-9)
    assert trained.corrector(2.0) == pytest.approx(PAPER_CORRECTOR(2.0), abs=0.02)


def test_result_fields(trained):
    assert trained.method == "lm"
    assert trained.restarts_run == 8
    assert trained.stop_reasons[trained.best_restart] == "goal"
    assert len(trained.restart_mse) == len(trained.restart_histories) == 8
    assert trained.history == trained.restart_histories[trained.best_restart]
    assert trained.history[-1] == pytest.approx(trained.mse)
    assert trained.history[0] > trained.history[-1]
    assert "converged" in trained.message
    assert trained.seconds > 0
    s = trained.summary()
    assert s["converged"] is True and s["iterations"] == len(trained.history) - 1
    assert s["history_mse_m2"] == pytest.approx(trained.history)


def test_the_smoothest_converged_restart_is_kept(trained, data):
    means, _ = data
    x, y = means / 100, TRAIN_CM / 100
    assert trained.roughness_m == pytest.approx(training.roughness_m(trained.corrector, x, y))
    eligible = [i for i in range(trained.restarts_run)
                if trained.restart_increasing[i] and trained.restart_mse[i] <= GOAL_MSE_M2]
    whole = [i for i in eligible if trained.restart_increasing_whole[i]]
    eligible = whole or eligible
    assert len(eligible) >= 2  # a real choice was made
    assert trained.best_restart == min(eligible, key=lambda i: trained.restart_roughness_m[i])
    assert trained.roughness_m < 0.02


def test_roughness_by_hand():
    # a straight corrector through the pairs has no roughness; a bump shows up
    x = np.array([0.1, 0.2, 0.3])
    assert training.roughness_m(lambda v: v, x, x) == 0.0
    bump = training.roughness_m(lambda v: v + 0.01 * (np.abs(v - 0.15) < 1e-9), x, x)
    assert bump == pytest.approx(0.01)


def test_deterministic_for_a_seed(data):
    means, _ = data
    a = train_corrector(means / 100, TRAIN_CM / 100, seed=7, restarts=2)
    b = train_corrector(means / 100, TRAIN_CM / 100, seed=7, restarts=2)
    c = train_corrector(means / 100, TRAIN_CM / 100, seed=8, restarts=2)
    np.testing.assert_array_equal(a.corrector.to_vector(), b.corrector.to_vector())
    assert a.history == b.history
    assert not np.array_equal(a.corrector.to_vector(), c.corrector.to_vector())


def test_progress_reports_every_iteration(data):
    means, _ = data
    calls = []
    r = train_corrector(means / 100, TRAIN_CM / 100, seed=0, restarts=2,
                        progress=lambda i, mse: calls.append((i, mse)))
    its = [i for i, _ in calls]
    assert its == list(range(1, len(calls) + 1))
    total = sum(len(h) - 1 for h in r.restart_histories)
    assert len(calls) == total
    flat = [m for h in r.restart_histories for m in h[1:]]
    np.testing.assert_allclose([m for _, m in calls], flat)


def test_cancel_event_stops_training(data):
    means, _ = data
    stop = threading.Event()
    seen = []

    def progress(i, mse):
        seen.append(i)
        if i == 5:
            stop.set()

    with pytest.raises(TrainingCancelled, match="previous corrector"):
        train_corrector(means / 100, TRAIN_CM / 100, progress=progress, cancel=stop)
    assert seen[-1] == 5  # checked between iterations: nothing ran after the request


def test_cancel_callable_before_start(data):
    means, _ = data
    with pytest.raises(TrainingCancelled):
        train_corrector(means / 100, TRAIN_CM / 100, cancel=lambda: True)


def test_not_converging_is_reported(data):
    means, _ = data
    r = train_corrector(means / 100, TRAIN_CM / 100, restarts=2, max_iter=40, goal_mse=1e-9)
    assert not r.converged
    assert r.message.startswith("did not converge: no restart reached the goal MSE 1e-09")
    assert "40 iterations" in r.message and "Try more restarts" in r.message
    assert all(len(h) <= 41 for h in r.restart_histories)
    assert r.mse == min(r.restart_mse) > 1e-9


def test_fewer_pairs_than_weights_still_trains_and_says_so(data):
    means, held = data
    sel = slice(None, None, 3)  # 10 stations, 30 cm apart
    r = train_corrector(means[sel] / 100, TRAIN_CM[sel] / 100, seed=0)
    assert r.method == "lm" and r.converged
    assert "under-determined" in r.message and "29" in r.message
    assert rms(r.corrector.correct_cm(means[sel]) - TRAIN_CM[sel]) < 0.5 + 1e-6
    assert rms(r.corrector.correct_cm(held) - HELD_CM) < 3.0


def test_scipy_solver_is_minpack_lm_and_falls_back_to_trf(data):
    means, held = data
    r = train_corrector(means / 100, TRAIN_CM / 100, seed=0, solver="scipy")
    assert r.method == "scipy-lm"
    assert r.converged, r.message
    assert rms(r.corrector.correct_cm(held) - HELD_CM) < 1.0
    sel = slice(None, None, 3)
    few = train_corrector(means[sel] / 100, TRAIN_CM[sel] / 100, seed=0, restarts=2,
                          solver="scipy")
    assert few.method == "scipy-trf"
    assert "trf" in few.message and "29" in few.message
    assert rms(few.corrector.correct_cm(means[sel]) - TRAIN_CM[sel]) < 1.0


def test_repeatable_in_a_fresh_process(data, tmp_path):
    """Same seed, same bits, in another interpreter (heap and addresses differ)."""
    means, _ = data
    np.save(tmp_path / "means.npy", means)
    code = (
        "import sys, numpy as np\n"
        "from irmap_gui.core.training import train_corrector\n"
        f"m = np.load({str(tmp_path / 'means.npy')!r})\n"
        "junk = [np.empty(k * 37 + 5) for k in range(50)]\n"  # a different heap
        "r = train_corrector(m / 100, np.arange(10.0, 301.0, 10.0) / 100, seed=3, restarts=3)\n"
        "sys.stdout.write(r.corrector.to_vector().tobytes().hex())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    here = train_corrector(means / 100, TRAIN_CM / 100, seed=3, restarts=3)
    assert out == here.corrector.to_vector().tobytes().hex()


def test_decreasing_targets_never_give_a_usable_corrector():
    x = np.linspace(0.1, 3.0, 30)
    r = train_corrector(x, 3.1 - x, restarts=2)
    assert not r.converged
    assert "increases with the reading" in r.message


@pytest.mark.parametrize("reading,true,match", [
    ([0.1, 0.2], [0.1, 0.2], "at least 3"),
    ([0.1, 0.2, 0.3], [0.1, 0.2], "same length"),
    ([0.1, np.nan, 0.3], [0.1, 0.2, 0.3], "not finite"),
    ([0.1, 0.2, 0.3], [100.0, 200.0, 300.0], "centimetres"),
    ([0.2, 0.2, 0.2], [0.1, 0.2, 0.3], "no range"),
    ([-0.1, 0.2, 0.3], [0.1, 0.2, 0.3], "positive"),
])
def test_bad_inputs(reading, true, match):
    with pytest.raises((UserError, ValueError), match=match):
        train_corrector(reading, true)


def test_bad_parameters():
    x = np.linspace(0.1, 3.0, 30)
    with pytest.raises(UserError, match="restarts"):
        train_corrector(x, x, restarts=0)
    with pytest.raises(UserError, match="max_iter"):
        train_corrector(x, x, max_iter=0)
    with pytest.raises(UserError, match="goal_mse"):
        train_corrector(x, x, goal_mse=float("nan"))
    with pytest.raises(UserError, match="solver"):
        train_corrector(x, x, solver="adam")
    with pytest.raises(UserError, match="mu"):
        train_corrector(x, x, mu=0.0)


def test_stop_reasons_are_reported(data):
    means, _ = data
    r = train_corrector(means / 100, TRAIN_CM / 100, restarts=2, max_iter=5, goal_mse=1e-9)
    assert r.stop_reasons == ["iteration cap", "iteration cap"]
    assert "2 iteration cap" in r.message
