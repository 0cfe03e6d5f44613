"""Fault and bad-input probes, shared by the fast tests in this folder and the
long run of ``benchmarks/robustness.py``.

Each probe returns a dict of counts; a probe never raises for what the code
under test does wrong: it counts it (``unhandled``, ``wrong_loads``,
``log_lost``), so the benchmark can print every figure and the tests assert
the counts are zero.
"""

from __future__ import annotations

import io
import json
import random
import struct
import sys
import zipfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "store"))

from irmap_gui.store import session as S  # noqa: E402
from irmap_gui.store.session.model import (M_COUNTS, M_GRID, M_LOG, M_LOG_ODDS,  # noqa: E402
                                           M_SETTINGS, M_VIEW)
from session_helpers import make_session  # noqa: E402


def sessions_equal(a, b) -> bool:
    """Field by field: exactly what was saved."""
    return (bytes(a.log_bytes) == bytes(b.log_bytes)
            and np.array_equal(a.log_odds, b.log_odds) and a.log_odds.dtype == b.log_odds.dtype
            and np.array_equal(a.counts, b.counts) and a.counts.dtype == b.counts.dtype
            and np.array_equal(a.trajectory, b.trajectory)
            and (a.cell_cm, a.x0_cm, a.y0_cm) == (b.cell_cm, b.x0_cm, b.y0_cm)
            and a.scan_index == b.scan_index and a.settings == b.settings
            and a.calibration == b.calibration and a.view == b.view
            and a.manifest == b.manifest and a.sensor == b.sensor
            and (a.corrected_trajectory is None) == (b.corrected_trajectory is None)
            and (a.corrected_trajectory is None
                 or np.array_equal(a.corrected_trajectory, b.corrected_trajectory)))


def base_session(tmp: Path, seed: int = 5):
    """A saved session, its bytes and where the log's data lies in them."""
    import dataclasses

    from irmap_gui.core.sensors import load_sensor, spec_to_dict

    s = make_session(seed=seed, shape=(20, 24), n_poses=40)
    # every member a session can hold: the sensor profile and corrected poses too
    corrected = s.trajectory.copy()
    corrected[:, 1:3] += 4.25
    s = dataclasses.replace(s, corrected_trajectory=corrected,
                            sensor=spec_to_dict(load_sensor("urg-04lx")))
    path = tmp / "base.irmap"
    S.save_session(path, s)
    blob = path.read_bytes()
    with zipfile.ZipFile(io.BytesIO(blob)) as zf:
        info = zf.getinfo(M_LOG)
    nlen, elen = struct.unpack_from("<HH", blob, info.header_offset + 26)
    header = (info.header_offset, info.header_offset + 30 + nlen + elen)
    data = (header[1], header[1] + info.compress_size)
    return s, blob, header, data


def _one(path: Path, original, damage: tuple[int, int], log_span, counts: dict,
         truncated_at: int | None = None) -> None:
    """Load and recover one damaged file; count what happened."""
    counts["files"] += 1
    try:
        loaded = S.load_session(path)
    except S.SessionError:
        counts["refused"] += 1
    except Exception as exc:  # noqa: BLE001 - counted, that is the point
        counts["unhandled"] += 1
        counts.setdefault("examples", []).append(f"load: {type(exc).__name__}: {exc}"[:200])
    else:
        if sessions_equal(loaded, original):
            counts["loaded_exact"] += 1
        else:
            counts["wrong_loads"] += 1
            diff = [f for f in ("log_bytes", "log_odds", "counts", "trajectory", "settings",
                                "calibration", "view", "manifest", "scan_index", "cell_cm")
                    if not sessions_equal(
                        type(original)(**{**vars_of(original), f: getattr(loaded, f)}),
                        original)]
            counts.setdefault("examples", []).append(f"wrong load, damage at {damage}: {diff}")
    try:
        rec, _ = S.recover_session(path)
    except Exception as exc:  # noqa: BLE001
        counts["unhandled"] += 1
        counts.setdefault("examples", []).append(f"recover: {type(exc).__name__}: {exc}"[:200])
        return
    whole = rec.session()
    if whole is not None and not sessions_equal(whole, original):
        counts["wrong_loads"] += 1  # a recovered "whole" session that is not what was saved
        counts.setdefault("examples", []).append(f"wrong recovered session, damage at {damage}")
    log = bytes(original.log_bytes)
    lo, hi = damage
    if truncated_at is not None:
        if truncated_at >= log_span[1]:
            expect = log
        else:
            part = log[:max(truncated_at - log_span[0], 0)]
            expect = part[:part.rfind(b"\n") + 1]
        got = rec.log_bytes
        ok = (got is None and expect == b"") or got is not None and (
            got == log or log.startswith(got) and len(got) >= len(expect))
        if not ok:
            counts["log_lost"] += 1
        return
    if hi <= log_span[0] or lo >= log_span[1]:   # damage outside the log's bytes
        counts["outside_log"] += 1
        if rec.log_bytes != log or not rec.log_complete:
            counts["log_lost"] += 1
            counts.setdefault("examples", []).append(f"log lost, damage at {lo}")
    elif rec.log_complete and rec.log_bytes != log:
        counts["wrong_loads"] += 1  # a damaged log passed off as whole


def vars_of(s) -> dict:
    import dataclasses
    return {f.name: getattr(s, f.name) for f in dataclasses.fields(s)}


def new_counts() -> dict:
    return {"files": 0, "refused": 0, "loaded_exact": 0, "wrong_loads": 0, "unhandled": 0,
            "outside_log": 0, "log_lost": 0}


def damage_sweep(tmp: Path, n_truncations: int, n_flips: int, seed: int = 0,
                 header_flips: bool = True) -> dict:
    """Truncations, random bit flips, every bit flip of the log's local header."""
    tmp.mkdir(parents=True, exist_ok=True)
    original, blob, header, data = base_session(tmp)
    rng = random.Random(seed)
    counts = new_counts()
    path = tmp / "damaged.irmap"
    for cut in sorted(rng.sample(range(len(blob)), min(n_truncations, len(blob)))):
        path.write_bytes(blob[:cut])
        _one(path, original, (cut, len(blob)), data, counts, truncated_at=cut)
    for _ in range(n_flips):
        b = bytearray(blob)
        at = rng.randrange(len(b))
        b[at] ^= 1 << rng.randrange(8)
        path.write_bytes(b)
        _one(path, original, (at, at + 1), data, counts)
    if header_flips:
        for at in range(*header):
            for bit in range(8):
                b = bytearray(blob)
                b[at] ^= 1 << bit
                path.write_bytes(b)
                _one(path, original, (at, at + 1), data, counts)
    return counts


# -- hostile archives --------------------------------------------------------------

def _rewrite(src: Path, dst: Path, replace: dict) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            zout.writestr(info.filename, replace.get(info.filename, zin.read(info.filename)))
    return dst


def _npy(shape, n_bytes: int, descr="<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False,
                                               "shape": shape})
    return buf.getvalue() + b"\0" * n_bytes


def hostile_archives(tmp: Path, bomb_mb: int = 64) -> list[tuple[str, Path]]:
    """(name, file) of archives made to hurt the reader."""
    tmp.mkdir(parents=True, exist_ok=True)
    _, blob, _, _ = base_session(tmp)
    src = tmp / "base.irmap"
    cal = json.loads(zipfile.ZipFile(src).read("calibration.json"))
    deep = "[" * 100_000 + "]" * 100_000
    out = []

    def add(name, replace):
        out.append((name, _rewrite(src, tmp / f"{name}.irmap", replace)))

    add("npy shape (-1, -8)", {M_LOG_ODDS: _npy((-1, -8), 64)})
    add("npy shape (2**40, 2**40)", {M_LOG_ODDS: _npy((1 << 40, 1 << 40), 64)})
    add("npy object dtype", {M_LOG_ODDS: _npy((2, 2), 32, "|O")})
    add("npy 3-D", {M_COUNTS: _npy((2, 2, 2), 32, "<u4")})
    add("settings nested 100k deep", {M_SETTINGS: deep})
    add("view nested 100k deep", {M_VIEW: '{"a":' * 50_000 + "1" + "}" * 50_000})
    add("grid rows 10**400", {M_GRID: json.dumps({"cell_cm": 5.0, "x0_cm": 0.0,
                                                       "y0_cm": 0.0, "rows": 0}).replace(
        '"rows": 0', '"rows": 1' + "0" * 400)})
    c1 = dict(cal, table=dict(cal["table"], counts=[10 ** 30] + cal["table"]["counts"][1:]))
    add("calibration counts 10**30", {"calibration.json": json.dumps(c1)})
    c2 = dict(cal, corrector=dict(cal["corrector"], b3=0))
    add("calibration weight 10**400", {"calibration.json": json.dumps(c2).replace(
        '"b3": 0', '"b3": 1' + "0" * 400)})
    c3 = dict(cal, readings_cm=[[1.0, [2.0]]] + [[1.0]] * (len(cal["table"]["counts"]) - 1))
    add("calibration ragged readings", {"calibration.json": json.dumps(c3)})
    m = json.loads(zipfile.ZipFile(src).read("manifest.json"))
    m.update({f"k{i}": 0 for i in range(700_000)})
    add("manifest 700k unknown keys", {"manifest.json": json.dumps(m)})
    # a map member whose deflate stream inflates far beyond its declared size
    bomb = tmp / "bomb map.irmap"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z:
        for info in zin.infolist():
            if info.filename == M_LOG_ODDS:
                z.writestr(info.filename, _npy((bomb_mb * 1024, 128), bomb_mb << 20))
            else:
                z.writestr(info.filename, zin.read(info.filename))
    out.append(("map member inflating to %d MB" % bomb_mb, bomb))
    return out


def hostile_probe(tmp: Path, bomb_mb: int = 64) -> dict:
    counts = {"archives": 0, "refused": 0, "loaded": 0, "unhandled": 0, "long_messages": 0}
    for name, path in hostile_archives(tmp, bomb_mb):
        counts["archives"] += 1
        try:
            S.load_session(path)
            counts["loaded"] += 1
        except S.SessionError as exc:
            counts["refused"] += 1
            if len(str(exc)) > 2000 or str(path) not in str(exc):
                counts["long_messages"] += 1
        except Exception as exc:  # noqa: BLE001
            counts["unhandled"] += 1
            counts.setdefault("examples", []).append(f"{name}: {type(exc).__name__}")
        try:
            S.recover_session(path)
        except Exception as exc:  # noqa: BLE001
            counts["unhandled"] += 1
            counts.setdefault("examples", []).append(f"{name} (recover): {type(exc).__name__}")
    return counts


# -- garbage logs --------------------------------------------------------------------

def garbage_log(path: Path, n_bytes: int, seed: int = 0, short_lines: float = 0.25) -> Path:
    """A log header, then ``n_bytes`` of bad lines: short ones (``x``), random
    bytes, TX/EV records by the thousand, over-long lines. ``short_lines`` is
    the share of the short ones (the slowest to read, line by line)."""
    rng = random.Random(seed)
    with open(path, "wb") as f:
        f.write(b"#irlog 1 {}\n")
        written = 0
        while written < n_bytes:
            u = rng.random()
            if u < short_lines:
                chunk = b"x\n" * 50_000
            else:
                kind = rng.randrange(3)
                if kind == 0:
                    chunk = rng.randbytes(100_000)
                elif kind == 1:
                    chunk = (b"1.0 TX $CMD,IDENT\\r\\n\n" * 400
                             + b'1.0 EV {"event":"n"}\n' * 400) * 10
                else:
                    chunk = b"1.0 RX " + b"A" * 300_000 + b"\n"
            f.write(chunk)
            written += len(chunk)
    return path


_REPLAY_CHILD = """
import json, sys
def hwm():  # this process's peak resident memory (ru_maxrss survives exec)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
from irmap_gui.store.replay import Replay
before = hwm()
r = Replay(sys.argv[1])
lines = sum(1 for _ in r.problems)
peak = hwm()
print(json.dumps({"baseline_rss": before, "peak_rss": peak, "problems": len(r.problems),
                  "warning_lines": lines, "events_kept": len(r.events),
                  "commands_kept": len(r.commands), "events": r.n_events,
                  "commands": r.n_commands}))
"""


def replay_probe(path: Path) -> dict:
    """Replay a log in a fresh process: peak resident memory (the process's
    own, imports included), problems counted, warning lines it would print."""
    import subprocess
    import time

    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", _REPLAY_CHILD, str(path)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        return {"file_bytes": path.stat().st_size, "unhandled": 1, "error": r.stderr[-500:]}
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out.update(file_bytes=path.stat().st_size, unhandled=0,
               seconds=time.perf_counter() - t0)
    return out


def hostile_cal_dict(tmp: Path) -> dict:
    """A valid calibration dict (the one the base session holds)."""
    tmp.mkdir(parents=True, exist_ok=True)
    if not (tmp / "base.irmap").exists():
        base_session(tmp)
    return json.loads(zipfile.ZipFile(tmp / "base.irmap").read("calibration.json"))
