"""The virtual robot's speed: in-process, through a pty at full speed, and log recording.

Run: ``python benchmarks/bench_simulator.py``. Prints how many times faster
than real time the in-process robot runs in the lecture room, the scan rate a
pyserial reader gets from ``start_pty(speed="max")``, and how long recording
the 635-scan paper run and scoring it with ``irmap evaluate`` take.
"""

from __future__ import annotations

import contextlib
import io
import tempfile
import time
from pathlib import Path

import serial

from irmap_gui.cli import main as irmap
from irmap_gui.device import protocol
from irmap_gui.device.simulator import VirtualRobot
from irmap_gui.device.virtual_port import start_pty


def in_process(seconds: float = 101.6) -> None:
    robot = VirtualRobot("lecture_room", seed=0)
    t0 = time.perf_counter()
    n = 0
    while robot.t_s < seconds:
        n += len(robot.advance(0.16))
    wall = time.perf_counter() - t0
    print(f"in-process robot: {seconds:.1f} s of device time ({robot.seq} scans, {n / 1e3:.0f} kB) "
          f"in {wall:.2f} s = {seconds / wall:.0f}x real time, {robot.seq / wall:.0f} scans/s")


def through_pty(wall_s: float = 3.0) -> None:
    with start_pty("lecture_room", seed=0, speed="max") as handle:
        dec = protocol.FrameDecoder()
        with serial.Serial(handle.path, 115200, timeout=0.05) as port:
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < wall_s:
                dec.feed(port.read(65536))
            wall = time.perf_counter() - t0
    scans = dec.stats.frames["SCAN"]
    print(f"pty at --speed max: {scans / wall:.0f} scans/s read by pyserial "
          f"({dec.stats.bytes_in / wall / 1e3:.0f} kB/s, {scans * 0.16 / wall:.0f}x real time), "
          f"{dec.stats.bad_frames} bad frames")


def record_and_evaluate() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "run.irlog"
        t0 = time.perf_counter()
        irmap(["simulate", "--log", str(log), "--quiet"])
        t1 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):  # the scores are not the point here
            irmap(["evaluate", str(log), "--mapping", "all", "--correction", "all", "--quiet", "--json"])
        t2 = time.perf_counter()
    print(f"irmap simulate --log (635 scans): {t1 - t0:.2f} s; "
          f"irmap evaluate, 3 mappings x 2 corrections: {t2 - t1:.2f} s")


if __name__ == "__main__":
    in_process()
    through_pty()
    record_and_evaluate()
