"""Replay of a long log: index pass, random access and sequential reading.

Run: ``python benchmarks/replay_index.py [--scans 10000]``. Writes a synthetic
log (an ODO frame every 20 ms and a SCAN every 160 ms, like the virtual robot)
into a temporary folder and prints how long ``Replay(path)`` takes, the mean
and worst time of ``scan(i)`` at random indices, and ``iter_scans`` throughput.
"""

from __future__ import annotations

import argparse
import math
import random
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from irmap_gui.device import protocol as P
from irmap_gui.store.irlog import LineRecorder, LogWriter
from irmap_gui.store.replay import Replay


def write_log(path: Path, n_scans: int) -> None:
    rng = np.random.default_rng(0)
    with LogWriter(path, meta={"source": "benchmark"}) as w:
        rec = LineRecorder(w)
        host = 1_800_000_000.0
        rec.feed(P.encode_identity(), host)
        for k in range(n_scans):
            for j in range(8):
                t = 160 * k + 20 * j
                th = 0.001 * t
                rec.feed(P.encode_odometry(t, int(3300 + 1000 * math.cos(th)),
                                           int(-3300 + 1000 * math.sin(th)),
                                           int(math.degrees(th) * 1000) % 360000, t, t), host + t / 1000)
            ranges = rng.integers(0, 3000, 91).tolist()
            rec.feed(P.encode_scan(k, 160 * k + 140, ranges), host + (160 * k + 141) / 1000)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=10000)
    ap.add_argument("--probes", type=int, default=200)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "long.irlog"
        t0 = time.perf_counter()
        write_log(path, args.scans)
        t_write = time.perf_counter() - t0
        size_mb = path.stat().st_size / 2**20
        t0 = time.perf_counter()
        rp = Replay(path)
        t_index = time.perf_counter() - t0
        assert rp.n_scans == args.scans, rp.n_scans
        rnd = random.Random(1)
        lat = []
        for _ in range(args.probes):
            i = rnd.randrange(rp.n_scans)
            t0 = time.perf_counter()
            s = rp.scan(i)
            lat.append((time.perf_counter() - t0) * 1000)
            assert s.seq == i
        t0 = time.perf_counter()
        n = sum(1 for _ in rp.iter_scans())
        t_iter = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i in range(rp.n_scans):
            rp.scan(i)
        t_seq = time.perf_counter() - t0
    print(f"log: {args.scans} scans, {size_mb:.1f} MB (written in {t_write:.2f} s)")
    print(f"Replay(path) index pass: {t_index:.2f} s ({args.scans / t_index:.0f} scans/s)")
    print(f"scan(i) at random i: mean {statistics.mean(lat):.2f} ms, max {max(lat):.2f} ms "
          f"({args.probes} probes)")
    print(f"iter_scans(): {n} scans in {t_iter:.2f} s ({n / t_iter:.0f} scans/s)")
    print(f"scan(0), scan(1), ... in turn: {t_seq:.2f} s ({n / t_seq:.0f} scans/s)")


if __name__ == "__main__":
    main()
