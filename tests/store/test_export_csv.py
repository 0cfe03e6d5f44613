"""CSV exports read back with the csv module and numpy, compared with the session."""

import csv

import numpy as np

from irmap_gui.core.scan import Pose, Scan
from irmap_gui.store import export_csv as C
from irmap_gui.store.session import Session
from session_helpers import make_real_session


def test_trajectory_and_scans_round_trip(tmp_path):
    s, scans = make_real_session(tmp_path, n_scans=12)
    tp, sp = C.export_csv(tmp_path / "csv", s)
    with open(tp, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t_s", "x_cm", "y_cm", "theta_rad"]
    np.testing.assert_array_equal(np.array(rows[1:], dtype=float), s.trajectory)
    with open(sp, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(scans) == 12
    assert list(rows[0])[:6] == ["seq", "t_s", "host_t_s", "x_cm", "y_cm", "theta_rad"]
    assert list(rows[0])[-1] == "r90_cm" and len(rows[0]) == 6 + 91
    for row, scan in zip(rows, scans):
        assert int(row["seq"]) == scan.seq and float(row["t_s"]) == scan.t_s
        assert float(row["host_t_s"]) == scan.host_t_s
        assert (float(row["x_cm"]), float(row["y_cm"]), float(row["theta_rad"])) == (
            scan.pose.x_cm, scan.pose.y_cm, scan.pose.theta_rad)
        r = np.array([float(row[f"r{i}_cm"]) if row[f"r{i}_cm"] else np.nan for i in range(91)])
        np.testing.assert_array_equal(r, scan.ranges_cm)
    assert any(np.isnan(sc.ranges_cm).any() for sc in scans)  # empty fields were exercised


def test_scan_without_pose_and_numpy_reader(tmp_path):
    scans = [Scan(1, 0.16, np.r_[np.full(90, 123.4), np.nan]),
             Scan(2, 0.32, np.full(91, 10.0), Pose(1.0, -2.0, 0.5), 1.7e9)]
    text = C.scans_csv(scans)
    (tmp_path / "s.csv").write_text(text)
    a = np.genfromtxt(tmp_path / "s.csv", delimiter=",", skip_header=1)
    assert a.shape == (2, 97)
    assert np.isnan(a[0, 2:6]).all() and np.isnan(a[0, -1]) and a[0, 6] == 123.4
    np.testing.assert_array_equal(a[1, :6], [2, 0.32, 1.7e9, 1.0, -2.0, 0.5])


def test_empty_session_writes_headers_only(tmp_path):
    s = Session(log_bytes=b"#irlog 1 {}\n", log_odds=np.zeros((2, 2)),
                counts=np.zeros((2, 2), np.uint32), cell_cm=5.0, x0_cm=0.0, y0_cm=0.0)
    tp, sp = C.export_csv(tmp_path, s)
    assert tp.read_text() == "t_s,x_cm,y_cm,theta_rad\n"
    assert sp.read_text().count("\n") == 1
