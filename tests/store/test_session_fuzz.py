"""Damaged sessions: truncations and bit flips at random offsets.

Every damaged file must either raise SessionError (a typed error naming the
file) or load as a session that validates; recovery must never raise either.
"""

import numpy as np
import pytest

from irmap_gui.store import session as S
from session_helpers import make_session

N_TRUNCATIONS = 150
N_FLIPS = 300


@pytest.fixture(scope="module")
def blob(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz") / "base.irmap"
    S.save_session(path, make_session(seed=5, shape=(20, 24), n_poses=30))
    return path.read_bytes()


def _check(path, outcomes):
    try:
        s = S.load_session(path)
    except S.SessionError as exc:
        assert str(path) in str(exc)
        outcomes["error"] += 1
    else:
        s.validate(path)  # a file that loads must validate
        outcomes["loaded"] += 1
    rec, problems = S.recover_session(path)
    assert isinstance(problems, list) and all(isinstance(p, str) for p in problems)
    if rec.log_bytes is not None:
        assert isinstance(rec.log_bytes, bytes)


def test_truncated_sessions(tmp_path, blob):
    rng = np.random.default_rng(1234)
    outcomes = {"error": 0, "loaded": 0}
    offsets = np.unique(np.concatenate([rng.integers(0, len(blob), N_TRUNCATIONS),
                                        [0, 1, 4, 30, len(blob) - 1, len(blob) - 22]]))
    path = tmp_path / "cut.irmap"
    for off in offsets:
        path.write_bytes(blob[:off])
        _check(path, outcomes)
    # a zip cut anywhere loses its central directory: nothing may load
    assert outcomes["loaded"] == 0 and outcomes["error"] == len(offsets)


def test_bit_flipped_sessions(tmp_path, blob):
    rng = np.random.default_rng(99)
    outcomes = {"error": 0, "loaded": 0}
    path = tmp_path / "flip.irmap"
    for _ in range(N_FLIPS):
        raw = bytearray(blob)
        for _ in range(int(rng.integers(1, 4))):
            raw[int(rng.integers(0, len(raw)))] ^= 1 << int(rng.integers(0, 8))
        path.write_bytes(bytes(raw))
        _check(path, outcomes)
    # most flips are caught (CRC, structure); some land in slack (timestamps, comments)
    assert outcomes["error"] > N_FLIPS // 2
    print(f"bit flips: {outcomes}")


def test_flip_in_the_log_is_recovered_whole(tmp_path, blob):
    import zipfile, io
    with zipfile.ZipFile(io.BytesIO(blob)) as zf:
        info = zf.getinfo(S.M_LOG)
    start = info.header_offset + 30 + len(S.M_LOG)
    raw = bytearray(blob)
    raw[start + 40] ^= 0x01
    path = tmp_path / "logflip.irmap"
    path.write_bytes(bytes(raw))
    with pytest.raises(S.SessionError, match="log.irlog"):
        S.load_session(path)
    rec, problems = S.recover_session(path)
    # stored, so the damage is one byte: every line is there, the damaged one differs
    assert len(rec.log_bytes) == info.file_size and not rec.log_complete
    assert rec.log_odds is not None and rec.settings is not None
    assert any("log.irlog" in p for p in problems)


def test_bit_flipped_real_session(tmp_path):
    """The committed fixture: a real log (stored) and 351 x 351 arrays (deflated)."""
    from pathlib import Path

    base = (Path(__file__).resolve().parents[1] / "data" / "session_v1.irmap").read_bytes()
    rng = np.random.default_rng(2024)
    outcomes = {"error": 0, "loaded": 0}
    path = tmp_path / "flip.irmap"
    for _ in range(100):
        raw = bytearray(base)
        raw[int(rng.integers(0, len(raw)))] ^= 1 << int(rng.integers(0, 8))
        path.write_bytes(bytes(raw))
        _check(path, outcomes)
    assert outcomes["error"] > 50
