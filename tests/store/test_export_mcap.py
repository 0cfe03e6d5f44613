"""MCAP export read back with mcap's own reader and mcap-protobuf-support's decoder."""

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from irmap_gui.core.corrector import PAPER_CORRECTOR
from irmap_gui.core.spec import PB9_01
from irmap_gui.store import export_mcap as X
from irmap_gui.store import session as S
from session_helpers import make_real_session, paper_calibration


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mcap")
    s, scans = make_real_session(tmp, n_scans=24)
    s.calibration = paper_calibration().to_dict()
    s.manifest = S.Manifest(created=s.manifest.created, notes="mcap test")
    path = tmp / "run.mcap"
    calls = []
    X.export_mcap(path, s, progress=lambda d, t: calls.append((d, t)))
    by_topic = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append((schema.name, message, decoded))
        f.seek(0)
        reader = make_reader(f)
        attachments = {a.name: a for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return s, scans, by_topic, attachments, metadata, summary, calls


def _yaw(q):
    return 2.0 * math.atan2(q.z, q.w)


def test_every_topic_has_the_foxglove_schema(exported):
    _, scans, by_topic, *_ = exported
    want = {"/map": "foxglove.Grid", "/scan": "foxglove.LaserScan",
            "/scan_corrected": "foxglove.LaserScan", "/tf": "foxglove.FrameTransform",
            "/path": "foxglove.PosesInFrame"}
    assert set(by_topic) == set(want)
    for topic, name in want.items():
        assert {sch for sch, _, _ in by_topic[topic]} == {name}
    assert len(by_topic["/scan"]) == len(scans) == len(by_topic["/scan_corrected"])
    assert len(by_topic["/tf"]) == len(scans) + 1


def test_grid_matches_the_session_map_with_rows_flipped(exported):
    s, _, by_topic, *_ = exported
    [(_, msg, g)] = by_topic["/map"]
    h, w = s.shape
    assert g.frame_id == "map" and g.column_count == w
    assert g.cell_stride == 4 and g.row_stride == 4 * w
    assert g.cell_size.x == pytest.approx(s.cell_cm / 100) and g.cell_size.y == pytest.approx(s.cell_cm / 100)
    [field] = g.fields
    assert field.name == "occupancy" and field.offset == 0 and field.type == 7  # FLOAT32
    data = np.frombuffer(g.data, dtype="<f4").reshape(-1, w)
    assert data.shape == (h, w)
    np.testing.assert_array_equal(data, np.flipud(s.probability()).astype(np.float32))
    # which world point each grid cell is, by Foxglove's rule: row r at pose.y + (r + 0.5) cell
    occ = np.argwhere(s.probability() > 0.9)
    assert len(occ) > 5
    for i, j in occ[:: max(1, len(occ) // 20)]:
        r_fox = h - 1 - i
        assert data[r_fox, j] == np.float32(s.probability()[i, j])
        x_m = g.pose.position.x + (j + 0.5) * g.cell_size.x
        y_m = g.pose.position.y + (r_fox + 0.5) * g.cell_size.y
        assert x_m * 100 == pytest.approx(s.x0_cm + j * s.cell_cm, abs=1e-6)
        assert y_m * 100 == pytest.approx(s.y0_cm - i * s.cell_cm, abs=1e-6)
    assert g.pose.orientation.w == 1.0
    # the map is stamped at the last scan
    assert msg.log_time == max(m.log_time for _, m, _ in by_topic["/scan"])


def test_scans_match_the_log(exported):
    s, scans, by_topic, *_ = exported
    angles = PB9_01.beam_angles_rad
    for (_, msg, d), (_, _, dc), scan in zip(by_topic["/scan"], by_topic["/scan_corrected"], scans):
        assert d.frame_id == "laser"
        assert d.start_angle == pytest.approx(angles[0]) and d.end_angle == pytest.approx(angles[-1])
        assert d.start_angle == pytest.approx(-math.radians(80.1))
        want = np.where(np.isnan(scan.ranges_cm), np.inf, scan.ranges_cm / 100.0)
        np.testing.assert_allclose(np.array(d.ranges), want, rtol=1e-12)
        corr = PAPER_CORRECTOR.correct_cm(scan.ranges_cm) / 100.0
        np.testing.assert_allclose(np.array(dc.ranges), np.where(np.isnan(corr), np.inf, corr),
                                   rtol=1e-12)
        # log time is the host receive time, to the nanosecond
        assert msg.log_time == X.time_ns(scan.host_t_s)
        stamp = d.timestamp.seconds + d.timestamp.nanos * 1e-9
        assert abs(stamp - scan.host_t_s) < 0.05
    # the device's even spacing survives in the stamps
    stamps = [d.timestamp.seconds + d.timestamp.nanos * 1e-9 for _, _, d in by_topic["/scan"]]
    np.testing.assert_allclose(np.diff(stamps), np.diff([sc.t_s for sc in scans]), atol=1e-6)


def test_transforms_and_path_match_the_trajectory(exported):
    s, scans, by_topic, *_ = exported
    tfs = [d for _, _, d in by_topic["/tf"]]
    mount = [t for t in tfs if t.child_frame_id == "laser"]
    assert len(mount) == 1 and mount[0].parent_frame_id == "base_link"
    assert mount[0].translation.x == pytest.approx(PB9_01.mount.x_cm / 100)
    robot = [t for t in tfs if t.child_frame_id == "base_link"]
    assert all(t.parent_frame_id == "map" for t in robot)
    assert len(robot) == len(s.trajectory)
    for t, row in zip(robot, s.trajectory):
        assert t.translation.x == pytest.approx(row[1] / 100, abs=1e-12)
        assert t.translation.y == pytest.approx(row[2] / 100, abs=1e-12)
        assert _yaw(t.rotation) == pytest.approx(row[3], abs=1e-12)
    paths = [d for _, _, d in by_topic["/path"]]
    assert len(paths) == math.ceil(len(scans) / X.PATH_EVERY)
    last = paths[-1]
    assert last.frame_id == "map" and len(last.poses) == len(s.trajectory)
    got = np.array([[p.position.x * 100, p.position.y * 100, _yaw(p.orientation)] for p in last.poses])
    np.testing.assert_allclose(got, s.trajectory[:, 1:], atol=1e-9)
    assert [len(p.poses) for p in paths] == sorted(len(p.poses) for p in paths)


def test_calibration_attachment_and_metadata(exported):
    s, _, _, attachments, metadata, summary, calls = exported
    cal = attachments["calibration.json"]
    assert cal.media_type == "application/json"
    assert json.loads(cal.data) == s.calibration
    md = metadata["irmap"]
    assert json.loads(md["settings"]) == s.settings
    assert md["notes"] == "mcap test" and md["created"] == s.manifest.created
    grid = json.loads(md["grid"])
    assert (grid["cell_cm"], grid["x0_cm"], grid["y0_cm"]) == (s.cell_cm, s.x0_cm, s.y0_cm)
    assert summary.statistics.message_count == sum(
        [1, 24, 24, 25, math.ceil(24 / X.PATH_EVERY)])
    assert calls[-1][0] == calls[-1][1]


def test_raw_correction_setting_leaves_out_corrected_scans(tmp_path):
    s, scans = make_real_session(tmp_path, n_scans=5)
    s.settings = dict(s.settings, correction="raw")
    path = tmp_path / "raw.mcap"
    X.export_mcap(path, s, scans=scans)
    with open(path, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "/scan_corrected" not in topics and "/scan" in topics


def test_export_failure_keeps_old_file(tmp_path):
    s, scans = make_real_session(tmp_path, n_scans=3)
    path = tmp_path / "keep.mcap"
    path.write_bytes(b"old")
    with pytest.raises(ZeroDivisionError):
        X.export_mcap(path, s, scans=scans, progress=lambda d, t: 1 / 0)
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix != ".irlog") == ["keep.mcap"]


def test_map_as_it_grew_ends_in_the_sessions_map(tmp_path):
    s, scans = make_real_session(tmp_path, n_scans=24)
    path = tmp_path / "grow.mcap"
    X.export_mcap(path, s, scans=scans, map_every=12)
    with open(path, "rb") as f:
        grids = [(m.log_time, d) for _, c, m, d in make_reader(
            f, decoder_factories=[DecoderFactory()]).iter_decoded_messages() if c.topic == "/map"]
    assert len(grids) == 3  # after 12 and 24 scans, and the final map
    data = [np.frombuffer(g.data, "<f4") for _, g in grids]
    assert not np.array_equal(data[0], data[1])  # the map grew between them
    # re-mapping the session's log gives its map bit for bit
    np.testing.assert_array_equal(data[1], data[2])
    assert [t for t, _ in grids] == sorted(t for t, _ in grids)
    with pytest.raises(ValueError, match="map_every"):
        X.export_mcap(tmp_path / "bad.mcap", s, scans=scans, map_every=-1)
