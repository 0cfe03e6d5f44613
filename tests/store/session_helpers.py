"""A small synthetic session for the store tests (no mapper needed)."""

import numpy as np

from irmap_gui.store.session import Manifest, Session


def make_session(seed: int = 0, shape=(30, 40), n_poses: int = 12, with_calibration=True):
    rng = np.random.default_rng(seed)
    log_odds = rng.normal(0.0, 2.0, size=shape)
    log_odds[rng.random(shape) < 0.3] = 0.0
    counts = rng.integers(0, 20, size=shape).astype(np.uint32)
    counts[log_odds == 0.0] = 0
    t = np.arange(n_poses) * 0.16
    traj = np.column_stack([t, 330.0 + 3.0 * np.arange(n_poses), -330.0 - np.arange(n_poses),
                            np.linspace(0.0, 1.0, n_poses)])
    log = b"".join(b"$SCAN,%d,%d,1,2,3*ABCD\t%.3f\n" % (i, i * 160, 1.7e9 + i)
                   for i in range(n_poses))
    cal = {"format": "irmap-calibration", "version": 1, "sigma_coeffs": [1e-4, -1.7e-3, 0.7544]}
    return Session(
        log_bytes=log, log_odds=log_odds, counts=counts, cell_cm=5.0, x0_cm=-2.5 * seed,
        y0_cm=10.0, trajectory=traj, scan_index=n_poses,
        settings={"alpha": 0.1, "r_max_cm": 300.0, "mapping": "bayes",
                  "mount": {"x_cm": 12.0, "y_cm": 0.0, "theta_rad": 0.0}},
        calibration=cal if with_calibration else None,
        view={"zoom": 1.5, "layers": ["map", "trajectory"]},
        manifest=Manifest(created="2026-12-13T21:30:00Z", notes="lecture room, run 3 – ü"),
    )


def assert_sessions_equal(a: Session, b: Session):
    assert a.log_bytes == b.log_bytes
    np.testing.assert_array_equal(a.log_odds, b.log_odds)
    assert a.log_odds.dtype == b.log_odds.dtype == np.float64
    np.testing.assert_array_equal(a.counts, b.counts)
    assert a.counts.dtype == b.counts.dtype == np.uint32
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert (a.cell_cm, a.x0_cm, a.y0_cm) == (b.cell_cm, b.x0_cm, b.y0_cm)
    assert a.scan_index == b.scan_index
    assert a.settings == b.settings
    assert a.calibration == b.calibration
    assert a.view == b.view
    assert a.manifest == b.manifest
