"""recover_session gives back the sensor profile and the corrected trajectory when they survived."""

from __future__ import annotations

import dataclasses
import os
import sys
import zipfile

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from session_helpers import make_session  # noqa: E402

from irmap_gui.core.sensors import load_sensor, spec_to_dict  # noqa: E402
from irmap_gui.store import session as S  # noqa: E402
from irmap_gui.store.session.model import M_CORRECTED, M_SENSOR  # noqa: E402


@pytest.fixture
def saved(tmp_path):
    base = make_session(seed=4)
    corrected = base.trajectory.copy()
    corrected[:, 1] += 12.5
    s = dataclasses.replace(base, corrected_trajectory=corrected,
                            sensor=spec_to_dict(load_sensor("urg-04lx")))
    path = S.save_session(tmp_path / "urg.irmap", s)
    return path, S.load_session(path)


def _equal(a: S.Session, b: S.Session) -> None:
    np.testing.assert_array_equal(a.corrected_trajectory, b.corrected_trajectory)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    np.testing.assert_array_equal(a.log_odds, b.log_odds)
    assert a.sensor == b.sensor and a.log_bytes == b.log_bytes and a.settings == b.settings


def test_an_intact_session_recovers_whole_with_its_sensor_and_corrected_poses(saved):
    path, s = saved
    rec, problems = S.recover_session(path)
    assert rec.sensor == s.sensor and rec.sensor["name"] == "urg-04lx"
    np.testing.assert_array_equal(rec.corrected_trajectory, s.corrected_trajectory)
    whole = rec.session()
    assert whole is not None and whole.sensor_spec().name == "urg-04lx"
    _equal(whole, s)


def test_without_its_central_directory_the_parts_come_from_the_local_headers(saved, tmp_path):
    path, s = saved
    data = path.read_bytes()
    cut = tmp_path / "cut.irmap"
    # cut inside the directory: the members' data are all there, the directory is not
    cut.write_bytes(data[:data.find(b"PK\x01\x02")])
    with pytest.raises(S.SessionError):
        S.load_session(cut)
    rec, problems = S.recover_session(cut)
    assert any("directory" in p for p in problems)
    assert rec.sensor == s.sensor
    np.testing.assert_array_equal(rec.corrected_trajectory, s.corrected_trajectory)
    whole = rec.session()
    assert whole is not None
    _equal(whole, s)


@pytest.mark.parametrize("member", [M_SENSOR, M_CORRECTED])
def test_a_lost_sensor_or_corrected_trajectory_is_said_and_no_whole_session_is_made(saved, tmp_path,
                                                                                     member):
    path, s = saved
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    # damage the member's data (its CRC no longer matches), nothing else
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data[start + info.compress_size // 2] ^= 0xFF
    bad = tmp_path / "bad.irmap"
    bad.write_bytes(bytes(data))
    rec, problems = S.recover_session(bad)
    assert member in rec.lost_parts and any(member in p for p in problems)
    assert rec.session() is None  # it would not be what was saved
    assert rec.log_complete and rec.log_bytes == s.log_bytes
    other = M_CORRECTED if member == M_SENSOR else M_SENSOR
    assert (rec.sensor if other == M_SENSOR else rec.corrected_trajectory) is not None


def test_a_pb9_session_without_those_parts_still_recovers_whole(tmp_path):
    s = make_session(seed=5)
    path = S.save_session(tmp_path / "pb9.irmap", s)
    rec, _ = S.recover_session(path)
    assert rec.sensor is None and rec.corrected_trajectory is None and rec.lost_parts == []
    assert rec.session() is not None


def test_a_damaged_name_in_the_directory_does_not_lose_that_member_silently(saved, tmp_path):
    from irmap_gui.store.session.model import M_CALIBRATION

    path, s = saved
    data = bytearray(path.read_bytes())
    at = data.rfind(M_CALIBRATION.encode())  # its name in the central directory (written last)
    data[at + 14] ^= 0x01
    bad = tmp_path / "name.irmap"
    bad.write_bytes(bytes(data))
    rec, problems = S.recover_session(bad)
    assert not rec.directory_whole and any("unexpected" in p for p in problems)
    assert rec.calibration == s.calibration  # found by its local header instead
    whole = rec.session()
    assert whole is not None and whole.calibration == s.calibration
    _equal(whole, s)


def test_a_file_cut_inside_a_late_member_never_passes_for_a_whole_session(saved, tmp_path):
    path, s = saved
    data = path.read_bytes()
    with zipfile.ZipFile(path) as zf:
        at = zf.getinfo(M_CORRECTED).header_offset
    for cut in (at + 10, at + 45, at + 200):  # in its header, its name, its data
        p = tmp_path / f"cut{cut}.irmap"
        p.write_bytes(data[:cut])
        rec, _ = S.recover_session(p)
        assert rec.session() is None, cut
        assert rec.log_complete and rec.sensor == s.sensor


def test_a_directory_ended_early_by_a_damaged_length_is_not_taken_as_the_whole_list(saved, tmp_path):
    # one bit more in a directory entry's name length makes zipfile stop reading the
    # directory there, without an error: the members after it are then simply not listed
    import struct

    path, s = saved
    data = bytearray(path.read_bytes())
    at = data.find(b"PK\x01\x02")
    entries = []
    while at >= 0:
        n, m, k = struct.unpack_from("<HHH", data, at + 28)
        entries.append((at, bytes(data[at + 46:at + 46 + n]).decode()))
        at = data.find(b"PK\x01\x02", at + 46 + n + m + k)
    at, name = next((a, n) for a, n in entries if n == M_CORRECTED)
    data[at + 28] += 64    # the corrected poses' entry: its name now runs over the entries after it
    bad = tmp_path / "bad.irmap"
    bad.write_bytes(bytes(data))
    with zipfile.ZipFile(bad) as zf:
        assert M_CORRECTED not in zf.namelist() and "view.json" not in zf.namelist()
    rec, problems = S.recover_session(bad)
    assert any("directory damaged" in p for p in problems)
    whole = rec.session()
    # the parts come from the local headers instead, every one intact, so the session is whole
    assert whole is not None
    _equal(whole, s)
    assert whole.view == s.view
