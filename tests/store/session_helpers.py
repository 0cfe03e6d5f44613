"""A small synthetic session for the store tests (no mapper needed)."""

import numpy as np

from irmap_gui.core.spec import PB9_01
from irmap_gui.store.session import Manifest, Session


def paper_calibration():
    """A valid calibration: the paper's corrector and eq. 1, a synthetic table."""
    from irmap_gui.core.calibration import Calibration, CalibrationTable
    from irmap_gui.core.corrector import PAPER_CORRECTOR
    from irmap_gui.core.spec import SIGMA_PAPER

    d = np.arange(10.0, 310.0, 10.0)
    table = CalibrationTable(distances_cm=d, means_cm=d * 1.02,
                             stds_cm=1e-4 * d * d - 1.7e-3 * d + 0.7544,
                             counts=np.full(len(d), 200))
    return Calibration(PAPER_CORRECTOR, SIGMA_PAPER, table,
                       meta={"created": "2026-12-13T21:00:00Z"})


def make_session(seed: int = 0, shape=(30, 40), n_poses: int = 12, with_calibration=True):
    rng = np.random.default_rng(seed)
    log_odds = rng.normal(0.0, 2.0, size=shape)
    log_odds[rng.random(shape) < 0.3] = 0.0
    counts = rng.integers(0, 20, size=shape).astype(np.uint32)
    counts[log_odds == 0.0] = 0
    t = np.arange(n_poses) * 0.16
    traj = np.column_stack([t, 330.0 + 3.0 * np.arange(n_poses), -330.0 - np.arange(n_poses),
                            np.linspace(0.0, 1.0, n_poses)])
    # an irlog with host events only (no scans): enough for the store's own tests
    log = b"#irlog 1 {}\n" + b"".join(
        b'%.6f EV {"event":"note","text":"pose %d"}\n' % (1.7e9 + i, i) for i in range(n_poses))
    cal = paper_calibration().to_dict()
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


def record_virtual_log(path, n_scans: int = 30, seed: int = 1, world: str = "lecture_room"):
    """Record a short real ``.irlog`` of the virtual robot (no wall clock, no threads)."""
    from irmap_gui.device.simulator import VirtualRobot
    from irmap_gui.store.irlog import LineRecorder, LogWriter

    robot = VirtualRobot(world, seed=seed)
    t0 = 1_765_660_000.0
    with LogWriter(path, {"port": "virtual", "world": world}, clock=lambda: t0) as w:
        rec = LineRecorder(w)
        w.write_event("connected", host_t_s=t0, port="virtual")
        seen = 0
        while seen < n_scans:
            data = robot.advance(0.04)
            seen += data.count(b"$SCAN")
            rec.feed(data, t0 + robot.t_s + 0.002)
        rec.flush(t0 + robot.t_s)
    return path


def make_real_session(tmp_path, n_scans: int = 30, seed: int = 1):
    """A session of a real short run: virtual robot log -> decoder -> mapper."""
    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.store.session import scans_from_log, session_from_run

    log = record_virtual_log(tmp_path / f"run{seed}.irlog", n_scans=n_scans, seed=seed)
    scans, problems = scans_from_log(log.read_bytes())
    assert not problems
    mapper = Mapper(MapperSettings(), spec=PB9_01)
    mapped = []
    for s in scans:
        if s.pose is not None:
            mapper.step(s.pose, s.ranges_cm)
            mapped.append(s)
    return session_from_run(log, mapper, mapped, notes="virtual run"), scans
