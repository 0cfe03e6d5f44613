"""Session files: round trips, validation, hostile archives, recovery, old versions."""

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from irmap_gui.store import session as S
from irmap_gui.store.session import archive
from session_helpers import assert_sessions_equal, make_session

DATA = Path(__file__).resolve().parents[1] / "data"


def _members(path):
    with zipfile.ZipFile(path) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist()}


def _write_zip(path, members, compress=zipfile.ZIP_DEFLATED):
    with zipfile.ZipFile(path, "w", compression=compress) as zf:
        for name, data in members.items():
            zf.writestr(name, data)


@pytest.mark.parametrize("with_calibration", [True, False])
def test_round_trip_keeps_everything(tmp_path, with_calibration):
    s = make_session(seed=3, with_calibration=with_calibration)
    path = tmp_path / "run.irmap"
    S.save_session(path, s)
    back = S.load_session(path)
    assert_sessions_equal(s, back)
    # the raw log is stored, byte for byte, uncompressed (damage stays local)
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(S.M_LOG)
        assert info.compress_type == zipfile.ZIP_STORED
        assert zf.read(info) == s.log_bytes
        assert (S.M_CALIBRATION in zf.namelist()) == with_calibration
        assert zf.namelist()[:2] == [S.M_MANIFEST, S.M_LOG]
    # the manifest is plain JSON with the documented fields
    manifest = json.loads(_members(path)[S.M_MANIFEST])
    assert manifest == {"format": "irmap-session", "version": 1, "app_version": s.manifest.app_version,
                        "created": "2026-12-13T21:30:00Z", "notes": s.notes, "scan_index": 12}


def test_same_session_saves_to_identical_bytes(tmp_path):
    s = make_session(seed=1)
    S.save_session(tmp_path / "a.irmap", s)
    S.save_session(tmp_path / "b.irmap", S.load_session(tmp_path / "a.irmap"))
    assert (tmp_path / "a.irmap").read_bytes() == (tmp_path / "b.irmap").read_bytes()


def test_progress_reports_bytes_up_to_total(tmp_path):
    calls = []
    S.save_session(tmp_path / "p.irmap", make_session(), progress=lambda d, t: calls.append((d, t)))
    assert calls and calls[-1][0] == calls[-1][1]
    done = [d for d, _ in calls]
    assert done == sorted(done)
    total = sum(len(d) for _, d, _ in S.session_members(make_session()))
    assert calls[-1][1] == total


def test_invalid_session_is_refused_before_writing(tmp_path):
    s = make_session()
    s.log_odds[0, 0] = np.nan
    path = tmp_path / "x.irmap"
    with pytest.raises(S.SessionError, match="log_odds.npy.*NaN"):
        S.save_session(path, s)
    assert not path.exists() and list(tmp_path.iterdir()) == []


def test_save_failure_keeps_old_file(tmp_path):
    path = tmp_path / "keep.irmap"
    S.save_session(path, make_session(seed=1))
    old = path.read_bytes()
    with pytest.raises(OSError):
        S.save_session(tmp_path / "nofolder" / "x.irmap", make_session())
    bad = make_session(seed=2)
    bad.counts = bad.counts.astype(np.int64)
    with pytest.raises(S.SessionError, match="counts"):
        S.save_session(path, bad)
    assert path.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.irmap"]


def _rewrite(src, dst, change):
    m = _members(src)
    change(m)
    _write_zip(dst, m)


def _saved_without_setting(tmp_path, new, key):
    """``new``'s copy with the settings field ``key`` taken out: a session saved before it existed."""
    old = tmp_path / f"without-{key}.irmap"

    def drop(m):
        d = json.loads(m[S.M_SETTINGS])
        del d[key]
        m[S.M_SETTINGS] = json.dumps(d).encode()

    _rewrite(new, old, drop)
    return old


@pytest.mark.parametrize("change, pattern", [
    (lambda m: m.update({S.M_MANIFEST: b'{"format": "zip", "version": 1}'}), "not an irmap session"),
    (lambda m: m.update({S.M_MANIFEST: json.dumps({"format": "irmap-session", "version": 9,
                                                    "app_version": "9.0"}).encode()}),
     "newer irmap"),
    (lambda m: m.update({S.M_MANIFEST: b'{"format": "irmap-session", "version": "1"}'}),
     "version must be an integer"),
    (lambda m: m.pop(S.M_LOG_ODDS), "missing: map/log_odds.npy"),
    (lambda m: m.pop(S.M_MANIFEST), "no manifest.json"),
    (lambda m: m.update({"extra.bin": b"x"}), "unexpected member"),
    (lambda m: m.update({"../evil.py": b"x"}), "unsafe member path"),
    (lambda m: m.update({"/etc/passwd": b"x"}), "unsafe member path"),
    (lambda m: m.update({S.M_SETTINGS: b"[1, 2]"}), "settings.json: must be a JSON object"),
    (lambda m: m.update({S.M_SETTINGS: b'{"alpha": NaN}'}), "settings.json: not valid JSON"),
    (lambda m: m.update({S.M_GRID: b'{"cell_cm": -5, "x0_cm": 0, "y0_cm": 0}'}), "cell_cm"),
    (lambda m: m.update({S.M_GRID: b'{"cell_cm": 5, "x0_cm": "a", "y0_cm": 0}'}), "x0_cm"),
    (lambda m: m.update({S.M_COUNTS: m[S.M_COUNTS][:-8]}), "counts.npy: shape"),
    (lambda m: m.update({S.M_LOG_ODDS: b"not an npy file"}), "log_odds.npy: not a valid .npy"),
    (lambda m: m.update({S.M_TRAJECTORY: _npy(np.zeros((3, 3)))}), "trajectory"),
    (lambda m: m.update({S.M_COUNTS: _npy(np.zeros((30, 40), np.int64))}), "dtype"),
    (lambda m: m.update({S.M_COUNTS: _npy(np.zeros((3, 4), np.uint32))}), "counts"),
    (lambda m: m.update({S.M_LOG_ODDS: _npy(np.array([None, 1], dtype=object))}), "dtype object"),
    (lambda m: m.update({S.M_SETTINGS: b'{"alpha": 5.0}'}), "settings.json: invalid mapper settings"),
    (lambda m: m.update({S.M_SETTINGS: b'{"bogus": 1}'}), "settings.json: .*bogus"),
    (lambda m: m.update({S.M_CALIBRATION: b'{"format": "other"}'}), "calibration.json: invalid"),
])
def test_bad_members_give_session_errors_naming_them(tmp_path, change, pattern):
    good = tmp_path / "good.irmap"
    S.save_session(good, make_session())
    bad = tmp_path / "bad.irmap"
    _rewrite(good, bad, change)
    with pytest.raises(S.SessionError, match=pattern) as info:
        S.load_session(bad)
    assert str(bad) in str(info.value)


def _npy(a):
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


def test_pickled_array_is_never_unpickled(tmp_path):
    # an object array whose unpickling would run code: must be refused unread
    class Boom:
        def __reduce__(self):
            return (Path(tmp_path / "pwned").touch, ())

    good = tmp_path / "good.irmap"
    S.save_session(good, make_session())
    bad = tmp_path / "bad.irmap"
    _rewrite(good, bad, lambda m: m.update({S.M_TRAJECTORY: _npy(np.array([Boom()], dtype=object))}))
    with pytest.raises(S.SessionError, match="trajectory.npy"):
        S.load_session(bad)
    assert not (tmp_path / "pwned").exists()


def test_decompression_bomb_stops_at_the_cap(tmp_path, monkeypatch):
    monkeypatch.setattr(archive, "MAX_JSON_BYTES", 4096)  # the cap the reader applies
    good = tmp_path / "good.irmap"
    S.save_session(good, make_session())
    m = _members(good)
    bad = tmp_path / "bomb.irmap"
    _write_zip(bad, {**m, S.M_VIEW: b'{"a": "' + b" " * 10_000_000 + b'"}'})
    with pytest.raises(S.SessionError, match="view.json: .*limit"):
        S.load_session(bad)


def test_lying_central_directory_size_is_caught(tmp_path, monkeypatch):
    monkeypatch.setattr(archive, "MAX_JSON_BYTES", 4096)  # the cap the reader applies
    good = tmp_path / "good.irmap"
    S.save_session(good, make_session())
    m = _members(good)
    bad = tmp_path / "liar.irmap"
    _write_zip(bad, {**m, S.M_VIEW: b'{"a": "' + b" " * 100_000 + b'"}'})
    raw = bytearray(bad.read_bytes())
    # patch the uncompressed size of view.json in its central directory entry to 10
    name = S.M_VIEW.encode()
    cd = raw.rfind(b"PK\x01\x02", 0, raw.rfind(name))
    raw[cd + 24:cd + 28] = (10).to_bytes(4, "little")
    bad.write_bytes(bytes(raw))
    with pytest.raises(S.SessionError, match="view.json"):
        S.load_session(bad)


def test_not_a_zip_and_missing_file(tmp_path):
    p = tmp_path / "log.irmap"
    p.write_bytes(b"$SCAN,1,2,3*0000\n" * 10)
    with pytest.raises(S.SessionError, match="not a readable session archive"):
        S.load_session(p)
    with pytest.raises(FileNotFoundError):
        S.load_session(tmp_path / "nope.irmap")
    empty = tmp_path / "empty.irmap"
    empty.write_bytes(b"")
    with pytest.raises(S.SessionError):
        S.load_session(empty)


def test_recover_truncated_file_gives_the_log_up_to_the_cut(tmp_path):
    s = make_session(n_poses=400)
    path = tmp_path / "run.irmap"
    S.save_session(path, s)
    blob = path.read_bytes()
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(S.M_LOG)
    log_start = info.header_offset + 30 + len(S.M_LOG)
    # cut in the middle of the raw log
    cut = log_start + len(s.log_bytes) // 2 + 7
    (tmp_path / "cut.irmap").write_bytes(blob[:cut])
    with pytest.raises(S.SessionError):
        S.load_session(tmp_path / "cut.irmap")
    rec, problems = S.recover_session(tmp_path / "cut.irmap")
    assert not rec.log_complete and rec.session() is None
    assert rec.log_bytes and s.log_bytes.startswith(rec.log_bytes)
    assert rec.log_bytes.endswith(b"\n")
    assert len(rec.log_bytes) > len(s.log_bytes) // 2 - 100
    assert rec.manifest == s.manifest
    assert any("log.irlog" in p and "cut short" in p for p in problems)
    assert any("map/log_odds.npy: lost" in p for p in problems)
    # cut after the log: the log and the small members come back whole
    cut2 = log_start + len(s.log_bytes) + 200
    (tmp_path / "cut2.irmap").write_bytes(blob[:cut2])
    rec2, problems2 = S.recover_session(tmp_path / "cut2.irmap")
    assert rec2.log_complete and rec2.log_bytes == s.log_bytes
    assert rec2.settings == s.settings


def test_recover_intact_file_gives_the_whole_session(tmp_path):
    s = make_session()
    S.save_session(tmp_path / "ok.irmap", s)
    rec, problems = S.recover_session(tmp_path / "ok.irmap")
    assert problems == []
    assert_sessions_equal(rec.session(), s)


def test_recover_damaged_map_keeps_the_rest(tmp_path):
    s = make_session()
    path = tmp_path / "ok.irmap"
    S.save_session(path, s)
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(S.M_LOG_ODDS)
    raw[info.header_offset + 30 + len(S.M_LOG_ODDS) + 50] ^= 0x55  # inside the deflate data
    path.write_bytes(bytes(raw))
    with pytest.raises(S.SessionError, match="log_odds.npy"):
        S.load_session(path)
    rec, problems = S.recover_session(path)
    assert rec.log_complete and rec.log_bytes == s.log_bytes
    assert rec.log_odds is None and rec.counts is not None
    assert any("log_odds.npy" in p for p in problems)


def test_session_from_run_with_duck_typed_grid(tmp_path):
    class Grid:
        log_odds = np.zeros((5, 6))
        counts = np.ones((5, 6), np.uint32)
        cell_cm, x0_cm, y0_cm = 5.0, 0.0, 0.0

    log = tmp_path / "run.irlog"
    log.write_bytes(b"hello\n")
    traj = np.array([[0.0, 330.0, -330.0, 0.0], [0.16, 333.0, -330.0, 0.01]])
    s = S.session_from_run(log, Grid(), traj, settings={"alpha": 0.2}, notes="n")
    assert s.log_bytes == b"hello\n" and s.scan_index == 2 and s.notes == "n"
    assert s.log_odds is not Grid.log_odds  # copied
    S.save_session(tmp_path / "r.irmap", s)
    assert_sessions_equal(S.load_session(tmp_path / "r.irmap"), s)
    with pytest.raises(ValueError, match="trajectory"):
        S.session_from_run(b"", Grid(), np.zeros((3, 2)))


def test_first_version_session_still_loads():
    path = DATA / "session_v1.irmap"
    s = S.load_session(path)
    assert s.manifest.version == 1 and s.manifest.format == "irmap-session"
    assert s.log_bytes.startswith(b"") and len(s.log_bytes) > 0
    assert s.log_odds.shape == s.counts.shape and s.log_odds.ndim == 2
    assert s.trajectory.shape[1] == 4 and s.trajectory.shape[0] > 0
    expected = json.loads((DATA / "session_v1.expected.json").read_text())
    assert s.scan_index == expected["scan_index"]
    assert list(s.log_odds.shape) == expected["shape"]
    assert s.manifest.created == expected["created"]
    assert float(s.log_odds.sum()) == pytest.approx(expected["log_odds_sum"], rel=1e-12)
    assert int(s.counts.sum()) == expected["counts_sum"]
    assert len(s.log_bytes) == expected["log_bytes"]
    assert int(np.count_nonzero(s.counts)) == expected["observed_cells"]
    # its parts still rebuild into today's objects, and its log still decodes
    s.mapper_settings()
    assert len(s.scans()) >= s.scan_index


def test_real_run_reloads_and_remaps_bit_for_bit(tmp_path):
    from session_helpers import make_real_session

    s, scans = make_real_session(tmp_path, n_scans=25)
    path = tmp_path / "real.irmap"
    S.save_session(path, s)
    back = S.load_session(path)
    assert_sessions_equal(back, s)
    # re-running the mapper on the session's own log gives its map, bit for bit
    mapper = back.make_mapper()
    n = 0
    for scan in back.scans():
        if scan.pose is not None:
            mapper.step(scan.pose, scan.ranges_cm)
            n += 1
    assert n == back.scan_index == len(back.trajectory) == 25
    assert np.array_equal(mapper.grid.log_odds, back.log_odds)
    assert np.array_equal(mapper.grid.counts, back.counts)
    assert (mapper.grid.x0_cm, mapper.grid.y0_cm, mapper.grid.cell_cm) == (back.x0_cm, back.y0_cm,
                                                                           back.cell_cm)
    np.testing.assert_array_equal(back.trajectory[:, 0], [sc.t_s for sc in scans[:25]])


from hypothesis import given, settings as hsettings, strategies as st  # noqa: E402


@hsettings(max_examples=25, deadline=None)
@given(h=st.integers(1, 30), w=st.integers(1, 30), n=st.integers(0, 15),
       cell=st.sampled_from([1.0, 2.5, 5.0, 10.0]),
       x0=st.floats(-5000, 5000, allow_nan=False), y0=st.floats(-5000, 5000, allow_nan=False),
       notes=st.text(max_size=40), seed=st.integers(0, 2**16),
       log=st.binary(max_size=300), with_cal=st.booleans())
def test_round_trip_property(tmp_path_factory, h, w, n, cell, x0, y0, notes, seed, log, with_cal):
    from session_helpers import paper_calibration

    rng = np.random.default_rng(seed)
    s = S.Session(log_bytes=log, log_odds=rng.normal(0, 3, (h, w)),
                  counts=rng.integers(0, 2**32 - 1, (h, w), dtype=np.uint32), cell_cm=cell,
                  x0_cm=x0, y0_cm=y0, trajectory=rng.normal(0, 100, (n, 4)), scan_index=n,
                  settings={"alpha": float(rng.uniform(0, 0.9))},
                  calibration=paper_calibration().to_dict() if with_cal else None,
                  manifest=S.Manifest(notes=notes))
    path = tmp_path_factory.mktemp("prop") / "p.irmap"
    S.save_session(path, s)
    assert_sessions_equal(S.load_session(path), s)


def test_session_from_snapshot_takes_the_trajectory_from_the_log(tmp_path):
    from irmap_gui.core.snapshot import MapSnapshot

    fixture = S.load_session(DATA / "session_v1.irmap")
    snap = MapSnapshot(version=1, scan_index=12, log_odds=fixture.log_odds,
                       counts=fixture.counts, cell_cm=5.0, x0_cm=fixture.x0_cm,
                       y0_cm=fixture.y0_cm)
    log = tmp_path / "run.irlog"
    log.write_bytes(fixture.log_bytes)
    s = S.session_from_snapshot(snap, log, settings=fixture.settings, notes="from the view")
    assert s.scan_index == 12 and s.log_bytes == fixture.log_bytes
    np.testing.assert_array_equal(s.trajectory, fixture.trajectory[:12])
    np.testing.assert_array_equal(s.log_odds, fixture.log_odds)
    empty = S.session_from_snapshot(snap)
    assert empty.trajectory.shape == (0, 4) and empty.scans() == []
    S.save_session(tmp_path / "e.irmap", empty)
    assert S.load_session(tmp_path / "e.irmap").scan_index == 12


def test_cropped_keeps_world_positions():
    s = make_session(seed=2, shape=(30, 40))
    s.counts[:] = 0
    s.counts[10:15, 20:22] = 3
    c = s.cropped(2)
    assert c.shape == (5 + 4, 2 + 4)
    np.testing.assert_array_equal(c.log_odds, s.log_odds[8:17, 18:24])
    # cell (0, 0) of the crop is where cell (8, 18) was
    assert (c.x0_cm, c.y0_cm) == (s.x0_cm + 18 * s.cell_cm, s.y0_cm - 8 * s.cell_cm)
    assert s.observed_bounds(100) == (0, 30, 0, 40)  # clipped to the grid
    s.counts[:] = 0
    assert s.cropped(3).shape == s.shape  # nothing observed: the whole grid
    c.validate()


def test_probability_of_extreme_log_odds_without_warnings():
    import warnings

    s = make_session(shape=(2, 3))
    s.log_odds = np.array([[-1e6, -40.0, 0.0], [5.0, 800.0, 1e300]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = s.probability()
    assert p[0, 0] < 1e-17 and p[0, 2] == 0.5 and p[1, 2] == 1.0
    assert p[1, 0] == pytest.approx(1 / (1 + np.exp(-5.0)))


def test_bad_settings_name_the_file_and_member(tmp_path):
    """The settings go through MapperSettings.from_dict; its errors name the file and member."""
    good = tmp_path / "good.irmap"
    S.save_session(good, make_session())
    for settings, why in (({"alpha": 2.0}, "alpha"), ({"no_such_field": 1}, "no_such_field"),
                          ({"mount": 3}, "mount")):
        bad = tmp_path / "bad.irmap"
        _rewrite(good, bad, lambda m, st=settings: m.update({S.M_SETTINGS: json.dumps(st).encode()}))
        with pytest.raises(S.SessionError, match=why) as err:
            S.load_session(bad)
        assert err.value.member == S.M_SETTINGS and err.value.path == str(bad)
        assert str(err.value).startswith(f"{bad}: settings.json: invalid mapper settings")


def test_package_keeps_the_public_names():
    from irmap_gui.store.session import loaders, model

    assert S.Session is model.Session and S.load_session is loaders.load_session
    assert loaders._LOADERS[1] is loaders._load_v1 and max(loaders._LOADERS) == S.FORMAT_VERSION



def test_a_session_saved_before_the_extent_existed_loads_with_two_sigma(tmp_path):
    from dataclasses import replace

    from irmap_gui.core.settings import MapperSettings

    new = tmp_path / "new.irmap"
    S.save_session(new, replace(make_session(), settings=MapperSettings(extent_sigma=1.5).to_dict()))
    assert S.load_session(new).mapper_settings().extent_sigma == 1.5
    old = _saved_without_setting(tmp_path, new, "extent_sigma")
    assert S.load_session(old).mapper_settings().extent_sigma == 2.0


def test_a_session_saved_before_the_bayesian_upper_bound_maps_with_the_old_clamp(tmp_path):
    from dataclasses import replace

    from irmap_gui.core.settings import MapperSettings

    new = tmp_path / "new.irmap"
    S.save_session(new, replace(make_session(), settings=MapperSettings().to_dict()))
    assert S.load_session(new).mapper_settings().bayes_clamp_high == 50.0
    old = _saved_without_setting(tmp_path, new, "bayes_clamp_high")
    s = S.load_session(old).mapper_settings()
    assert s.bayes_clamp_high is None
    assert s.clamp_for_mapping == tuple(MapperSettings().clamp_logodds)


def test_a_session_keeps_deskew_and_one_saved_before_it_maps_without(tmp_path):
    from dataclasses import replace

    from irmap_gui.core.settings import MapperSettings

    off = tmp_path / "off.irmap"
    S.save_session(off, replace(make_session(), settings=MapperSettings(deskew=False).to_dict()))
    assert S.load_session(off).mapper_settings().deskew is False
    new = tmp_path / "new.irmap"
    S.save_session(new, replace(make_session(), settings=MapperSettings().to_dict()))
    assert S.load_session(new).mapper_settings().deskew is True
    old = _saved_without_setting(tmp_path, new, "deskew")
    assert S.load_session(old).mapper_settings().deskew is False
