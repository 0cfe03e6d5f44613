"""Robustness probes, the long run: damaged sessions, garbage logs, decoder fuzz.

    python benchmarks/robustness.py [--budget S] [--sessions N] [--log-mb MB]
    nice -n 10 python benchmarks/robustness.py --fuzz-only --budget 3600


Prints one table of figures and exits 1 when a goal is missed (an unhandled
exception, a silently wrong load, an intact log byte not recovered, memory
above 2 x the file + 200 MB, more than 100 warning lines). The fast part of
the same probes runs in the test suite (``tests/robustness/``).

- **damaged sessions**: ``--sessions`` damaged copies of a saved session
  (a third truncations, the rest single-bit flips at random offsets, plus
  every single-bit flip of the log member's local header); each load must
  raise ``SessionError`` or give back exactly what was saved (compared field
  by field), and when the damage lies outside the log's bytes, recovery must
  give back the whole log.
- **hostile archives**: lying ``.npy`` shapes, a map member inflating far
  beyond its declared size, JSON nested 100 k deep, integers of 10**400,
  700 k unknown manifest keys.
- **garbage logs**: a ``--log-mb`` log of bad lines (short lines, random
  bytes, millions of TX/EV records, over-long lines) replayed in a fresh
  process; its peak resident memory and its warning lines.
- **decoder fuzz** (``tests/robustness/fuzz.py``), for ``--budget``
  seconds: every decoder and log reader (the irmap ``FrameDecoder``, the
  SCIP 2.0 ``ScipDecoder``, the CARMEN, ROS 2 bag, MCAP and recorded-SCIP
  readers) fed random bytes and mutations and splices of valid input by a
  fast mutation loop (the budget less atheris's share and a tenth; each
  stream decoded whole and in random chunks, which must agree), under
  ``atheris`` (coverage-guided, from the valid inputs; ``--atheris-share``
  of the budget, a tenth by default, when it is installed), and the log record parser,
  irlog reader, session loader and calibration reader with hypothesis (the
  rest). One row per decoder: inputs, unhandled exceptions, chunking
  differences, hangs (an input over 2 s). ``--fuzz-only`` runs just this.
- **peak memory per format** (``--fuzz-only`` skips it): the load and the
  replay of an irlog, a session, a CARMEN log, a ROS 2 bag and an MCAP file
  of ``--mem-mb`` MB each, in a fresh process; goal 2 x the file + 200 MB
  (``--memory-only`` runs just this).
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "robustness"))

import probes  # noqa: E402


def _fuzz(budget_s: float, tmp: Path) -> list[tuple[str, int, int]]:
    """(decoder, inputs, unhandled) for each decoder, the budget shared out."""
    from hypothesis import HealthCheck, given, settings, strategies as st

    from irmap_gui.core.calibration import Calibration
    from irmap_gui.device.protocol import FrameDecoder
    from irmap_gui.errors import FormatError
    from irmap_gui.store import session as S
    from irmap_gui.store.irlog import parse_record, read_log

    sample = (ROOT / "sample_logs" / "lecture_room.irlog").read_bytes()[:400_000]
    frames = [ln for ln in sample.split(b"\n") if b"$" in ln][:2000]
    session_blob = (tmp / "base.irmap").read_bytes()
    cal_text = json.dumps(probes.hostile_cal_dict(tmp))

    def mutate(data: bytes, rng: random.Random) -> bytes:
        b = bytearray(data)
        for _ in range(rng.randrange(1, 6)):
            op = rng.randrange(4)
            at = rng.randrange(len(b) + 1)
            if op == 0 and b:
                b[min(at, len(b) - 1)] ^= 1 << rng.randrange(8)
            elif op == 1:
                b[at:at] = rng.randbytes(rng.randrange(1, 8))
            elif op == 2:
                del b[at:at + rng.randrange(1, 16)]
            else:
                b[at:at] = rng.choice([b"$", b"\n", b",", b"\r\n", b"9" * 12, b"-"])
        return bytes(b)

    results = []

    def run(name, fn, expected, share):
        counts = {"n": 0, "bad": 0}
        deadline = time.perf_counter() + budget_s * share

        @settings(max_examples=200, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(st.integers(0, 2 ** 63), st.binary(max_size=64))
        def case(seed, raw):
            counts["n"] += 1
            try:
                fn(random.Random(seed), raw)
            except expected:
                pass
            except Exception as exc:  # noqa: BLE001 - counted
                counts["bad"] += 1
                if counts["bad"] <= 3:
                    print(f"{name}: {type(exc).__name__}: {exc}"[:300], file=sys.stderr)

        while time.perf_counter() < deadline:  # batches of 200 examples, new ones each
            case()
        results.append((name, counts["n"], counts["bad"]))

    def decoder(rng, raw):
        data = b"\n".join(mutate(rng.choice(frames), rng) for _ in range(rng.randrange(1, 20)))
        data = data + raw
        d = FrameDecoder()
        pos = 0
        while pos < len(data):
            step = rng.randrange(1, 64)
            d.feed(data[pos:pos + step])
            pos += step
        d.end_of_stream()

    def record(rng, raw):
        line = mutate(b'1765660000.123456 EV {"event":"note","text":"x"}\n', rng) + raw
        parse_record(line, 2, 0)

    log_path = tmp / "fuzz.irlog"

    def irlog(rng, raw):
        log_path.write_bytes(mutate(sample[:4000], rng) + raw)
        read_log(log_path)

    sess_path = tmp / "fuzz.irmap"

    def session(rng, raw):
        sess_path.write_bytes(mutate(session_blob, rng))
        try:
            S.load_session(sess_path)
        finally:
            S.recover_session(sess_path)

    cal_path = tmp / "fuzz.json"

    def calibration(rng, raw):
        cal_path.write_bytes(mutate(cal_text.encode(), rng))
        Calibration.load(cal_path)

    run("irlog record parser", record, (ValueError,), 0.25)
    run("irlog reader", irlog, (FormatError,), 0.25)
    run("session loader + recovery", session, (S.SessionError,), 0.25)
    run("calibration reader", calibration, (FormatError,), 0.25)
    return results


def _decoder_fuzz(budget_s: float, tmp: Path, nice: int = 0, atheris_share: float = 0.1,
                  seed: int = 11) -> list:
    """The mutation loop and atheris over every decoder and reader (``fuzz.Result`` rows)."""
    import fuzz

    def progress(results):
        n = sum(r.inputs for r in results)
        print(f"  ... {n:,} decoder inputs so far", file=sys.stderr, flush=True)

    results = fuzz.run_loop(tmp, seconds=(0.9 - atheris_share) * budget_s, seed=seed, save_dir=tmp / "findings",
                            progress=progress)
    if fuzz.atheris_available():
        names = [r.name for r in results]
        each = max(int(atheris_share * budget_s / len(names)), 5)
        for name in names:
            results.append(fuzz.run_atheris(name, seconds=each, nice=nice))
    else:
        print("atheris is not installed (no wheel for this Python?): mutation loop only",
              file=sys.stderr)
    return results


def _memory_rows(tmp: Path, mb: float) -> list:
    """Peak memory of a load and replay of each format (``tests/robustness/memory.py``)."""
    import memory

    rows = []
    for r in memory.memory_probe(memory.make_files(tmp, mb)):
        name = f"peak memory: {r['format']} of {r['file_bytes'] / 2**20:.1f} MB"
        if r["unhandled"]:
            rows.append((name, r["error"].strip().splitlines()[-1][:66], False))
            continue
        rows.append((name, f"{r['peak_rss'] / 2**20:.0f} MB (imports {r['baseline_rss'] / 2**20:.0f} MB, "
                     f"{r['scans']} scans; goal {r['goal_bytes'] / 2**20:.0f} MB)",
                     r["peak_rss"] <= r["goal_bytes"]))
    return rows


def _fuzz_rows(budget_s: float, tmp: Path, nice: int = 0, atheris_share: float = 0.1,
               seed: int = 11) -> list:
    rows = []
    total = 0
    for r in _decoder_fuzz(budget_s, tmp, nice, atheris_share, seed):
        total += r.inputs
        bad = r.unhandled + r.chunking + r.hangs
        fig = (f"{r.inputs:>10,} inputs, {r.unhandled} unhandled, {r.chunking} chunking, "
               f"{r.hangs} hangs ({r.engine})")
        rows.append((f"fuzz: {r.name}", fig, bad == 0))
        for ex in r.examples:
            print(f"  {r.name}: {ex}", file=sys.stderr)
    rows.append(("fuzz: decoder inputs in total", f"{total:,}", True))
    probes.base_session(tmp)
    for name, n_in, bad in _fuzz(0.1 * budget_s, tmp):
        rows.append((f"fuzz: {name}", f"{n_in:>10,} inputs, {bad} unhandled (hypothesis)",
                     bad == 0))
    return rows


class _Rows(list):
    """The table, each row printed as it comes (a long run shows its progress)."""

    def __init__(self):
        super().__init__()
        print(f"{'probe':<46}  {'figure':<66}  goal", flush=True)

    def append(self, row):
        super().append(row)
        name, fig, ok = row
        print(f"{name:<46}  {fig:<66}  {'ok' if ok else 'MISSED'}", flush=True)

    def __iadd__(self, rows):
        for r in rows:
            self.append(r)
        return self


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budget", type=float, default=600.0,
                    help="seconds for the decoder fuzz (default 600)")
    ap.add_argument("--sessions", type=int, default=10_000,
                    help="damaged sessions (default 10,000)")
    ap.add_argument("--log-mb", type=int, default=200, help="garbage log size (default 200)")
    ap.add_argument("--mem-mb", type=int, default=50,
                    help="size of each format's file in the memory probe (default 50)")
    ap.add_argument("--fuzz-only", action="store_true", help="the decoder fuzz alone")
    ap.add_argument("--memory-only", action="store_true", help="the peak memory per format alone")
    ap.add_argument("--nice", type=int, default=0, help="niceness of the atheris children")
    ap.add_argument("--atheris-share", type=float, default=0.1,
                    help="share of --budget for atheris, when installed (default 0.1)")
    ap.add_argument("--seed", type=int, default=11,
                    help="seed of the mutation loop (default 11): another seed, other inputs, so that "
                         "runs add up")
    args = ap.parse_args(argv)
    rows = _Rows()
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        if args.memory_only:
            rows += _memory_rows(tmp / "memory", args.mem_mb)
            return 0 if all(ok for _, _, ok in rows) else 1
        if args.fuzz_only:
            rows += _fuzz_rows(args.budget, tmp, args.nice, args.atheris_share, args.seed)
            return 0 if all(ok for _, _, ok in rows) else 1
        t0 = time.perf_counter()
        n = max(args.sessions - 312, 0)
        c = probes.damage_sweep(tmp / "sweep", n_truncations=n // 3, n_flips=n - n // 3,
                                seed=7)
        dt = time.perf_counter() - t0
        rows += [
            ("damaged sessions", f"{c['files']} in {dt:.0f} s "
             f"({c['refused']} refused, {c['loaded_exact']} loaded exactly)", True),
            ("  unhandled exceptions", str(c["unhandled"]), c["unhandled"] == 0),
            ("  silently wrong loads", str(c["wrong_loads"]), c["wrong_loads"] == 0),
            ("  damage outside the log: log not whole", f"{c['log_lost']} of "
             f"{c['outside_log']}", c["log_lost"] == 0),
        ]
        h = probes.hostile_probe(tmp / "hostile", bomb_mb=256)
        rows += [("hostile archives", f"{h['archives']} ({h['refused']} refused)", True),
                 ("  unhandled / loaded / long messages",
                  f"{h['unhandled']} / {h['loaded']} / {h['long_messages']}",
                  h["unhandled"] == h["loaded"] == h["long_messages"] == 0)]
        for share, label in ((0.05, "mostly long lines"), (0.5, "half short lines")):
            log = probes.garbage_log(tmp / "garbage.irlog", args.log_mb << 20, seed=3,
                                     short_lines=share)
            r = probes.replay_probe(log)
            log.unlink()
            if r.get("unhandled"):
                rows.append((f"garbage log {args.log_mb} MB ({label})", r["error"], False))
                continue
            limit = 2 * r["file_bytes"] + (200 << 20)
            rows += [
                (f"garbage log {args.log_mb} MB ({label})",
                 f"{r['problems']} problems, {r['events']} EV, {r['commands']} TX, "
                 f"{r['seconds']:.0f} s", True),
                ("  peak memory (goal <= 2 x file + 200 MB)",
                 f"{r['peak_rss'] / 2**20:.0f} MB (imports {r['baseline_rss'] / 2**20:.0f} MB;"
                 f" goal {limit / 2**20:.0f} MB)", r["peak_rss"] <= limit),
                ("  warning lines (goal <= 100)", str(r["warning_lines"]),
                 r["warning_lines"] <= 100),
            ]
        rows += _memory_rows(tmp / "memory", args.mem_mb)
        rows += _fuzz_rows(args.budget, tmp, args.nice, args.atheris_share, args.seed)
    return 0 if all(ok for _, _, ok in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
