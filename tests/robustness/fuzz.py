"""Decoder fuzz: every decoder and log reader fed random, mutated and spliced input.

Targets (:data:`TARGETS`):

- ``FrameDecoder`` (the irmap protocol, ``device/protocol.py``) and
  ``ScipDecoder`` (SCIP 2.0, ``device/scip.py``): byte streams made of valid
  frames or replies, mutated, spliced and mixed with random bytes. Each input
  is decoded twice, in one piece and in random chunks: any exception is
  unhandled, and any difference between the two (frames or counts) is a
  *chunking difference*.
- the CARMEN, ROS 2 bag, MCAP and recorded-SCIP log readers
  (``store/readers/``): a valid small file of each, mutated and cut, written
  and read back. A reader may refuse a file only with a ``UserError``
  (``LogReadError``) naming it; anything else is unhandled.

An input that takes longer than :data:`HANG_S` counts as a *hang* (and one
that never returns is stopped by an alarm and counted so). :func:`run_loop`
is the fast mutation loop; :func:`run_atheris` runs one target under
``atheris`` (coverage-guided, when it is installed) in a child process.
``benchmarks/robustness.py --fuzz-only`` runs both for a budget and prints
the table; the test suite runs a few thousand inputs of each.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: Seconds one input may take before it counts as a hang.
HANG_S = 2.0
#: An input still running after this many seconds is stopped (and counted a hang).
ALARM_S = 20

_TOKENS_IRMAP = [b"$", b"\n", b"\r\n", b",", b"*", b"-", b"9" * 12, b"$SCAN,", b"$ID,", b"$ODO,",
                 b"$ACK,", b"*0000", b"\x00", b"\xff", b"4294967295", b"-2147483649"]
_TOKENS_SCIP = [b"\n", b"\n\n", b"MD0044072501000\n", b"GD0044072501\n", b"99b\n", b"00P\n",
                b"0", b"?", b"\x7f", b"SCIP2.0\n", b"VV\n", b"PP\n", b";tag", b"0E", b"\r"]
_TOKENS_TEXT = [b"\n", b" ", b"nan", b"inf", b"-1", b"1e308", b"0", b"ROBOTLASER1 ", b"ODOM ",
                b"FLASER ", b"PARAM ", b"99999999999", b"#"]


# -- input generation ------------------------------------------------------------------
def mutate(data: bytes, rng: random.Random, tokens) -> bytes:
    """1 to 8 random edits: bit flips, byte values, inserts, deletes, repeats, tokens, cuts."""
    b = bytearray(data)
    for _ in range(rng.randrange(1, 9)):
        op = rng.randrange(8)
        at = rng.randrange(len(b) + 1)
        if op == 0 and b:
            b[min(at, len(b) - 1)] ^= 1 << rng.randrange(8)
        elif op == 1 and b:
            b[min(at, len(b) - 1)] = rng.choice((0, 0xFF, 0x7F, 0x80, 0x20, 0x0A, 0x24, 0x2C,
                                                 rng.randrange(256)))
        elif op == 2:
            b[at:at] = rng.randbytes(rng.randrange(1, 9))
        elif op == 3:
            del b[at:at + rng.randrange(1, 33)]
        elif op == 4 and b:
            n = rng.randrange(1, 65)
            b[at:at] = b[at:at + n] * rng.randrange(1, 4)
        elif op == 5:
            b[at:at] = rng.choice(tokens)
        elif op == 6:
            del b[at:]
        elif b:
            j = rng.randrange(len(b))
            b[at:at] = b[j:j + rng.randrange(1, 17)]
    return bytes(b)


def stream_input(rng: random.Random, seeds: list[bytes], tokens) -> bytes:
    """A byte stream for a decoder: random bytes, or valid pieces mutated, spliced and mixed."""
    kind = rng.randrange(10)
    if kind == 0:
        return rng.randbytes(rng.randrange(0, 257))
    parts = []
    for _ in range(rng.randrange(1, 6)):
        s = rng.choice(seeds)
        r = rng.randrange(4)
        if r == 0:
            parts.append(s)
        elif r == 1:
            parts.append(mutate(s, rng, tokens))
        elif r == 2:  # a splice: the head of one piece, the tail of another
            t = rng.choice(seeds)
            parts.append(s[:rng.randrange(len(s) + 1)] + t[rng.randrange(len(t) + 1):])
        else:
            parts.append(rng.randbytes(rng.randrange(1, 33)) + s)
    data = b"".join(parts)
    return mutate(data, rng, tokens) if kind == 1 else data


def file_input(rng: random.Random, seed: bytes, tokens) -> bytes:
    """A damaged copy of a valid file: mutated, cut, or spliced with itself."""
    kind = rng.randrange(6)
    if kind == 0:
        return seed[:rng.randrange(len(seed) + 1)]
    if kind == 1:
        i, j = sorted(rng.randrange(len(seed) + 1) for _ in range(2))
        return seed[:i] + seed[j:]
    if kind == 2:
        return rng.randbytes(rng.randrange(0, 512))
    return mutate(seed, rng, tokens)


def _chunks(data: bytes, rng: random.Random):
    pos = 0
    while pos < len(data):
        step = rng.choice((1, 2, 3, rng.randrange(1, 64), rng.randrange(1, 512)))
        yield data[pos:pos + step]
        pos += step


# -- the targets ---------------------------------------------------------------------
class ChunkingDifference(AssertionError):
    """A decoder gave other frames or counts for the same bytes cut differently."""


@dataclass
class Target:
    name: str
    make_input: object                 # (rng) -> bytes
    run: object                        # (data, rng) -> None; raises on a finding
    expected: tuple = ()               # exception types that are a proper refusal
    weight: float = 1.0                # share of the loop's time
    seeds: list = field(default_factory=list)  # valid inputs (atheris's starting corpus)


def _frame_key(frames):
    return [repr(f) for f in frames]


def _irmap_seeds() -> list[bytes]:
    from irmap_gui.device import protocol as P

    seeds = [P.encode_identity(), P.encode_scan(1, 100, [500 + 7 * i for i in range(91)]),
             P.encode_scan(2, 4294967295, [0] * 91), P.encode_odometry(20, 3300, -3300, 1500, 24, 24),
             P.encode_ack("START"), P.encode_ack("RATE", False, "bad value"), P.cmd_start(),
             P.encode_identity(n_beams=200), P.encode_scan(3, 5, [999] * 200)]
    sample = (ROOT / "sample_logs" / "lecture_room.irlog").read_bytes()[:60_000]
    for line in sample.split(b"\n")[1:200]:
        at = line.find(b" RX ")
        if at > 0:
            seeds.append(line[at + 4:].replace(b"\\r\\n", b"\r\n"))
    return seeds


def _irmap_target() -> Target:
    from irmap_gui.device.protocol import FrameDecoder

    seeds = _irmap_seeds()

    def run(data, rng):
        whole = FrameDecoder()
        a = whole.feed(data)
        whole.end_of_stream()
        cut = FrameDecoder()
        b = []
        for c in _chunks(data, rng):
            b += cut.feed(c)
        cut.end_of_stream()
        if _frame_key(a) != _frame_key(b) or whole.stats.as_dict() != cut.stats.as_dict():
            raise ChunkingDifference(f"{len(a)} vs {len(b)} frames, {whole.stats.as_dict()} vs "
                                     f"{cut.stats.as_dict()}")

    return Target("FrameDecoder (irmap protocol)",
                  lambda rng: stream_input(rng, seeds, _TOKENS_IRMAP), run, weight=3.0,
                  seeds=seeds)


def _scip_seeds() -> list[bytes]:
    from irmap_gui.device import scip as S

    vals = [20 + 11 * i for i in range(683)]
    return [S.encode_scan_reply(b"MD0044072501000", "99", 1234, vals),
            S.encode_scan_reply(b"GD0044072501", "00", 16777215, vals),
            S.encode_scan_reply(b"MD0000076801001;x", "99", 5, [4095] * 769, chars=2),
            S.encode_info_reply(b"PP", {"MODL": "URG-04LX", "DMIN": "20", "DMAX": "5600",
                                        "ARES": "1024", "AMIN": "44", "AMAX": "725",
                                        "AFRT": "384", "SCAN": "600"}),
            S.encode_info_reply(b"VV", {"VEND": "Hokuyo", "PROD": "URG-04LX"}),
            S.encode_reply(b"SCIP2.0", "0E"), S.encode_reply(b"BM", "02"),
            S.encode_reply(b"TM1", "00", S.timestamp_line(77)), S.cmd_scip20(),
            S.cmd_md(44, 725), b"QT\n0\n\n"]


def _scip_target() -> Target:
    from irmap_gui.device.scip import ScipDecoder

    seeds = _scip_seeds()

    def key(replies):
        return [(r.command, r.echo, r.status, r.tag, sorted(r.params.items()),
                 sorted(r.info.items()), r.timestamp,
                 None if r.values is None else r.values.tolist(), r.scip1) for r in replies]

    def run(data, rng):
        whole = ScipDecoder()
        a = whole.feed(data)
        whole.end_of_stream()
        cut = ScipDecoder()
        b = []
        for c in _chunks(data, rng):
            b += cut.feed(c)
        cut.end_of_stream()
        if key(a) != key(b) or whole.stats.as_dict() != cut.stats.as_dict():
            raise ChunkingDifference(f"{len(a)} vs {len(b)} replies, {whole.stats.as_dict()} "
                                     f"vs {cut.stats.as_dict()}")

    return Target("ScipDecoder (SCIP 2.0)", lambda rng: stream_input(rng, seeds, _TOKENS_SCIP),
                  run, weight=3.0, seeds=seeds)


def scip_log_bytes(tmp: Path, n_scans: int = 3) -> bytes:
    """A short recorded SCIP 2.0 run (``irmap record --scip``), made with the virtual URG."""
    from irmap_gui.device import scip as S
    from irmap_gui.device.virtual_urg import VirtualUrg
    from irmap_gui.store.recorder import Recorder

    path = tmp / "scip.irlog"
    urg = VirtualUrg("lecture_room", seed=1)
    rec = Recorder(path, meta={"protocol": "scip2"}, marker=False, overwrite=True)
    t = 1767225600.0
    for cmd in (S.cmd_scip20(), b"VV\n", b"PP\n", S.cmd_md(44, 725)):
        rec.tx(cmd, t)
        urg.handle(cmd)
        t += 0.01
        rec.rx(urg.advance(0.01), t)
    for _ in range(n_scans):
        t += 0.1
        rec.rx(urg.advance(0.1), t)
        odo = urg.take_odometry()
        if odo:
            rec.rx(odo, t)
    rec.close()
    return path.read_bytes()


def _reader_targets(tmp: Path) -> list[Target]:
    sys.path.insert(0, str(ROOT / "tests" / "store"))
    import readers_data as rd

    from irmap_gui.errors import UserError
    from irmap_gui.store.readers.carmen import read_carmen
    from irmap_gui.store.readers.mcap_reader import read_mcap
    from irmap_gui.store.readers.rosbag import read_rosbag
    from irmap_gui.store.readers.scip_log import read_scip_log

    run_ = rd.simulated_run(4, seed=2)
    work = tmp / "fuzz_files"
    work.mkdir(parents=True, exist_ok=True)

    carmen_seed = ("\n".join(rd.carmen_lines(run_)) + "\n").encode("ascii")
    carmen_seed += ("\n".join(rd.carmen_lines(run_, kind="FLASER")) + "\n").encode("ascii")
    mcap_seed = rd.write_mcap(work / "seed.mcap", run_).read_bytes()
    bag_dir = rd.write_bag(work / "seed_bag", run_)
    db3 = next(bag_dir.glob("*.db3"))
    bag_db_seed = db3.read_bytes()
    bag_meta_seed = (bag_dir / "metadata.yaml").read_bytes()
    scip_seed = scip_log_bytes(work)

    def file_reader(name, seed, suffix, read, tokens, weight):
        path = work / f"in{suffix}"

        def make(rng):
            return file_input(rng, seed, tokens)

        def run(data, rng):
            path.write_bytes(data)
            read(path)

        return Target(name, make, run, (UserError,), weight, [seed])

    bag_in = work / "bag_in"
    if bag_in.exists():
        shutil.rmtree(bag_in)
    bag_in.mkdir()

    def make_bag(rng):
        # the database damaged, or its metadata: one byte string, the two joined by a marker
        if rng.randrange(4) == 0:
            return b"META" + file_input(rng, bag_meta_seed, _TOKENS_TEXT)
        return b"DB3_" + file_input(rng, bag_db_seed, _TOKENS_TEXT)

    def run_bag(data, rng):
        for p in bag_in.iterdir():
            p.unlink()
        (bag_in / "metadata.yaml").write_bytes(data[4:] if data[:4] == b"META" else bag_meta_seed)
        (bag_in / db3.name).write_bytes(data[4:] if data[:4] == b"DB3_" else bag_db_seed)
        read_rosbag(bag_in)

    return [
        file_reader("CARMEN reader", carmen_seed, ".log", read_carmen, _TOKENS_TEXT, 1.0),
        Target("ROS 2 bag reader", make_bag, run_bag, (UserError,), 0.5,
               [b"DB3_" + bag_db_seed, b"META" + bag_meta_seed]),
        file_reader("MCAP reader", mcap_seed, ".mcap", read_mcap, _TOKENS_TEXT, 0.5),
        file_reader("SCIP log reader (scip2 irlog)", scip_seed, ".irlog", read_scip_log,
                    _TOKENS_SCIP + _TOKENS_TEXT, 1.0),
    ]


def targets(tmp: Path) -> list[Target]:
    return [_irmap_target(), _scip_target(), *_reader_targets(tmp)]


# -- the loop ------------------------------------------------------------------------
@dataclass
class Result:
    name: str
    inputs: int = 0
    unhandled: int = 0
    chunking: int = 0
    hangs: int = 0
    seconds: float = 0.0
    engine: str = "mutation loop"
    examples: list = field(default_factory=list)

    def add(self, other: "Result") -> None:
        self.inputs += other.inputs
        self.unhandled += other.unhandled
        self.chunking += other.chunking
        self.hangs += other.hangs
        self.seconds += other.seconds
        self.examples += other.examples[: max(0, 3 - len(self.examples))]


class _Alarm(BaseException):
    pass


def _on_alarm(signum, frame):
    raise _Alarm()


def run_target(t: Target, *, inputs: int | None = None, seconds: float | None = None,
               seed: int = 0, save_dir: Path | None = None) -> Result:
    """Feed ``t`` ``inputs`` inputs (or for ``seconds``); the counts of what went wrong."""
    rng = random.Random(seed)
    res = Result(t.name)
    use_alarm = hasattr(signal, "setitimer") and os.name == "posix"
    old = signal.signal(signal.SIGALRM, _on_alarm) if use_alarm else None
    t_start = time.perf_counter()
    stop_at = None if seconds is None else t_start + seconds
    try:
        while True:
            if inputs is not None and res.inputs >= inputs:
                break
            if stop_at is not None and res.inputs % 64 == 0 and time.perf_counter() >= stop_at:
                break
            case_seed = rng.getrandbits(64)
            r = random.Random(case_seed)
            data = t.make_input(r)
            res.inputs += 1
            t0 = time.perf_counter()
            finding = None
            if use_alarm:
                signal.setitimer(signal.ITIMER_REAL, ALARM_S)
            try:
                t.run(data, r)
            except _Alarm:
                res.hangs += 1
                finding = "hang (stopped)"
            except ChunkingDifference as exc:
                res.chunking += 1
                finding = f"chunking difference: {exc}"
            except t.expected:
                pass
            except Exception as exc:  # noqa: BLE001 - the finding itself
                res.unhandled += 1
                finding = f"{type(exc).__name__}: {exc}"
            finally:
                if use_alarm:
                    signal.setitimer(signal.ITIMER_REAL, 0)
            if finding is None and time.perf_counter() - t0 > HANG_S:
                res.hangs += 1
                finding = f"hang ({time.perf_counter() - t0:.1f} s)"
            if finding is not None and len(res.examples) < 3:
                res.examples.append(f"{finding[:300]} (case seed {case_seed})")
                if save_dir is not None:
                    save_dir.mkdir(parents=True, exist_ok=True)
                    (save_dir / f"{t.name.split()[0]}-{case_seed}.bin").write_bytes(data)
    finally:
        if use_alarm:
            signal.signal(signal.SIGALRM, old)
    res.seconds = time.perf_counter() - t_start
    return res


def run_loop(tmp: Path, *, seconds: float | None = None, inputs: int | None = None,
             seed: int = 0, save_dir: Path | None = None, progress=None) -> list[Result]:
    """Every target, its share of ``seconds`` (by weight), or ``inputs`` inputs each.

    Work is done in rounds of a few seconds per target, so a long budget
    interrupted keeps figures for every target.
    """
    ts = targets(tmp)
    results = [Result(t.name) for t in ts]
    if inputs is not None:
        for t, res in zip(ts, results):
            res.add(run_target(t, inputs=inputs, seed=seed, save_dir=save_dir))
        return results
    total_w = sum(t.weight for t in ts)
    end = time.perf_counter() + float(seconds)
    rnd = 0
    while time.perf_counter() < end:
        round_s = min(30.0, max(end - time.perf_counter(), 0.0))
        for i, (t, res) in enumerate(zip(ts, results)):
            res.add(run_target(t, seconds=round_s * t.weight / total_w,
                               seed=seed * 100_003 + rnd * 101 + i, save_dir=save_dir))
        rnd += 1
        if progress is not None:
            progress(results)
    return results


# -- atheris ---------------------------------------------------------------------------
def atheris_available() -> bool:
    try:
        import atheris  # noqa: F401
    except ImportError:
        return False
    return True


def _atheris_main(name: str, runs: int, seconds: int) -> None:  # pragma: no cover - child
    import atheris

    tmp = Path(tempfile.mkdtemp(prefix="irmap-atheris-"))
    with atheris.instrument_imports():
        import irmap_gui.device.protocol  # noqa: F401
        import irmap_gui.device.scip  # noqa: F401
        import irmap_gui.store.readers.carmen  # noqa: F401
        import irmap_gui.store.readers.scip_log  # noqa: F401
    t = next(x for x in targets(tmp) if x.name == name)

    def one(data: bytes):
        rng = random.Random(data[:8])
        try:
            t.run(data, rng)
        except t.expected:
            pass

    corpus = tmp / "corpus"
    corpus.mkdir()
    for i, s in enumerate(t.seeds):
        (corpus / f"seed{i}").write_bytes(s)
    atheris.Setup([sys.argv[0], f"-runs={runs}", f"-max_total_time={seconds}",
                   "-print_final_stats=1", f"-timeout={int(ALARM_S)}", "-rss_limit_mb=2048",
                   "-max_len=65536", str(corpus)], one)
    atheris.Fuzz()


def run_atheris(name: str, *, seconds: int, runs: int = 10**9, nice: int = 0) -> Result:
    """One target under atheris in a child process; its runs and whether it found a crash."""
    cmd = [sys.executable, str(Path(__file__)), "--atheris", name, str(runs), str(int(seconds))]
    if nice:
        cmd = ["nice", "-n", str(nice)] + cmd
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 300,
                       cwd=str(ROOT))
    res = Result(name, engine="atheris", seconds=time.perf_counter() - t0)
    err = p.stderr
    for line in err.splitlines():
        if "stat::number_of_executed_units:" in line:
            res.inputs = int(line.split(":")[-1])
    if "Uncaught Python exception" in err or "==ERROR" in err or p.returncode not in (0,):
        if "timeout" in err.lower() and "ALARM" in err:
            res.hangs += 1
        else:
            res.unhandled += 1
        tail = [ln for ln in err.splitlines() if "Error" in ln or "Exception" in ln][-3:]
        res.examples.append(" | ".join(tail)[:400] or f"exit {p.returncode}")
    return res


if __name__ == "__main__" and len(sys.argv) >= 5 and sys.argv[1] == "--atheris":
    sys.path.insert(0, str(ROOT))
    _atheris_main(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
