"""Disconnect latency of the serial link: pty master closed -> ``disconnected`` event.

Run: ``python benchmarks/link_disconnect_latency.py [--runs N]``. Prints the
median, 95th percentile and worst latency in ms (the goal is under 100 ms),
and how many reads the reader thread made per second while the line was idle
(a busy loop would make hundreds of thousands).
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time
import tty

from irmap_gui.device import protocol as P
from irmap_gui.device.link import SerialLink


def one_run(idle_s: float = 0.0) -> tuple[float, int]:
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    gone = threading.Event()
    t_event = [0.0]
    got = threading.Event()

    def on_event(ev):
        if ev.kind == "disconnected":
            t_event[0] = time.perf_counter()
            gone.set()

    link = SerialLink(path, on_event=on_event, on_frames=lambda f, t: got.set())
    reads = [0]
    ser = link._ser
    orig = ser.read

    def counting_read(n=1):
        reads[0] += 1
        return orig(n)

    ser.read = counting_read
    os.write(master, P.encode_scan(0, 0, [1000] * 91))
    got.wait(5)
    if idle_s:
        r0 = reads[0]
        time.sleep(idle_s)  # a benchmark, not a test: measure the idle read rate
        idle_reads = reads[0] - r0
    else:
        idle_reads = 0
    t0 = time.perf_counter()
    os.close(master)
    if not gone.wait(5):
        raise RuntimeError("no disconnected event within 5 s")
    link.close()
    os.close(slave)
    return (t_event[0] - t0) * 1000.0, idle_reads


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50)
    args = ap.parse_args()
    lat = [one_run()[0] for _ in range(args.runs)]
    _, idle = one_run(idle_s=1.0)
    lat.sort()
    p95 = lat[min(len(lat) - 1, int(0.95 * len(lat)))]
    print(f"disconnect latency over {args.runs} runs: median {statistics.median(lat):.2f} ms, "
          f"p95 {p95:.2f} ms, max {lat[-1]:.2f} ms (goal < 100 ms)")
    print(f"reader thread reads while idle: {idle} per second (read timeout 50 ms)")


if __name__ == "__main__":
    main()
