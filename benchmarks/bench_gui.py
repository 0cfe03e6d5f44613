"""GUI benchmark: GUI-thread stalls, display frames/s, seek time, time to a visible window.

    QT_QPA_PLATFORM=offscreen python benchmarks/bench_gui.py [--seconds S] [--skip-startup]
        [--skip-seek] [--log LOG] [--pose odometry|match|slam] [--loop-closure]

Prints figures; asserts nothing (speed depends on the machine).

- **Stall probe**: a 5 ms ``QTimer`` on the GUI thread records how late each
  tick comes; p99 and max of the lateness while (a) streaming from the
  virtual robot in real time, (b) replaying the sample log as fast as
  possible, (c) saving a session again and again while replaying. Goal:
  p99 <= 35 ms in every mode.
- **Display frames/s** with a 2001 x 2001 map (100 m at 5 cm) while replaying
  as fast as possible: map frames drawn per second. Goal: >= 35.
- **Seek** in a 10,000-scan log with checkpoints: time from the seek command
  to the map of that scan on screen. Goal: < 0.5 s.
- **Time to a visible window** of ``irmap-gui`` in a fresh process (numba's
  cache warm: the first run warms it). Goal: < 2 s.

While replaying, it also prints how long the mapping thread waited at the
display gate (:mod:`irmap_gui.pipeline.display_gate`) per second: the time
it left the interpreter to the window's frames. ``--log`` replays that log
instead of making a 10,000-scan one (which takes ~20 s).

``--pose`` maps with that pose setting throughout (default ``odometry``, the
paper's): ``--pose match`` measures the stalls and frame rate with
scan-to-map matching on (goals unchanged). ``--loop-closure``: replays a
drifting run round the corridor ring with ``slam`` and probes the GUI thread
while the loop-closure optimisation runs in the pipeline's thread and while
the run is re-mapped with the optimised poses.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("IRMAP_NO_USER_SETTINGS", "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_logs" / "lecture_room.irlog"

#: The pose setting of every window (``--pose``).
POSE = "odometry"


class StallProbe:
    """A 5 ms timer on the GUI thread; lateness of each tick, in ms."""

    def __init__(self, period_ms: int = 5):
        from PySide6.QtCore import Qt, QTimer

        self.period = period_ms / 1000.0
        self.late: list[float] = []
        self._last = None
        self.timer = QTimer()
        self.timer.setTimerType(Qt.TimerType.PreciseTimer)
        self.timer.setInterval(period_ms)
        self.timer.timeout.connect(self._tick)

    def _tick(self):
        now = time.perf_counter()
        if self._last is not None:
            self.late.append(max(0.0, (now - self._last - self.period) * 1000.0))
        self._last = now

    def start(self):
        self.late.clear()
        self._last = None
        self.timer.start()

    def stop(self) -> dict:
        self.timer.stop()
        a = np.asarray(self.late) if self.late else np.zeros(1)
        return {"ticks": len(self.late), "p50_ms": float(np.percentile(a, 50)),
                "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


def run_for(app, seconds: float, until=None):
    """Run the Qt event loop, as the app does, for `seconds` or until `until()` holds.

    A real event loop, not ``processEvents`` in a loop with sleeps: the loop
    waits in native code (the GIL released) and wakes at each timer's
    deadline, which is what the app's ``exec()`` does; a polling loop
    competes with the worker for the GIL at every turn and makes every timer
    late.
    """
    from PySide6.QtCore import QEventLoop, QTimer

    if until is not None and until():
        return True
    loop = QEventLoop()
    end = time.perf_counter() + seconds
    check = QTimer()
    check.setInterval(10)

    def look():
        if (until is not None and until()) or time.perf_counter() >= end:
            loop.quit()

    check.timeout.connect(look)
    check.start()
    QTimer.singleShot(max(0, int(seconds * 1000)), loop.quit)
    loop.exec()
    check.stop()
    return until() if until is not None else True


def make_window(tmp: Path, settings=None, **worker_kw):
    from irmap_gui.ui.main_window import MainWindow
    from irmap_gui.ui.settings_store import SettingsStore
    from irmap_gui.ui.worker import MappingWorker

    import dataclasses

    def factory(s, c, sp, rd):
        chosen = dataclasses.replace(settings if settings is not None else s, pose=POSE)
        return MappingWorker(chosen, c, spec=sp, recordings_dir=rd, **worker_kw)

    win = MainWindow(factory, settings_store=SettingsStore(tmp / f"s{time.monotonic_ns()}.ini"),
                     recordings_dir=tmp / "recordings", confirm=lambda *a: True, check_recovery=False)
    win.resize(1280, 800)
    win.show()
    return win


def fmt(d: dict) -> str:
    return f"p50 {d['p50_ms']:6.1f} ms   p99 {d['p99_ms']:6.1f} ms   max {d['max_ms']:6.1f} ms   ({d['ticks']} ticks)"


def bench_stalls(app, tmp: Path, log: Path, seconds: float) -> None:
    probe = StallProbe()
    print("GUI-thread stall probe (lateness of a 5 ms timer; goal p99 <= 35 ms)")

    win = make_window(tmp)
    win.connect_demo("lecture_room")
    run_for(app, 30, lambda: win.snapshot is not None and win.snapshot.scan_index > 3)
    probe.start()
    run_for(app, seconds)
    r = probe.stop()
    print(f"  streaming (virtual robot, real time): {fmt(r)}   mapped {win.snapshot.scan_index} scans")
    win.close()

    win = make_window(tmp)
    win.open_log(log)
    run_for(app, 60, lambda: win.replay_controls.n_scans > 0)
    win.replay_controls.set_speed(None)
    win.replay_controls.loop_button.setChecked(True)
    win.toggle_play()
    gate = gate_watch(win)
    probe.start()
    run_for(app, seconds)
    r = probe.stop()
    print(f"  replay as fast as possible:           {fmt(r)}   {gate()}")

    # saves one after the other for the whole phase: a p99 over one save's
    # few ticks would be its maximum
    probe.start()
    gate = gate_watch(win)
    t_end = time.perf_counter() + seconds
    times, saved = [], True
    while saved and time.perf_counter() < t_end:
        out = tmp / f"bench{len(times)}.irmap"
        t0 = time.perf_counter()
        win.save_session_to = out
        win.commands.save_session.emit(out, None)
        saved = run_for(app, 60, lambda: win._session_path == str(out))
        times.append(time.perf_counter() - t0)
    r = probe.stop()
    print(f"  saving sessions while replaying:      {fmt(r)}   ({len(times)} saves, median "
          f"{np.median(times):.2f} s, {'ok' if saved else 'FAILED'}; {gate()})")
    win.close()


def gate_watch(win):
    """A function that says how long the worker waited at the display gate, per second, since now."""
    gate = win.worker.pipeline.display_gate
    w0, f0, t0 = gate.waited_s, gate.frames, time.perf_counter()

    def said() -> str:
        dt = time.perf_counter() - t0
        return (f"worker waited for {gate.frames - f0} frames, {(gate.waited_s - w0) / dt * 1000:.0f} ms/s")

    return said


def bench_display(app, tmp: Path, log: Path, seconds: float) -> None:
    from irmap_gui.core.mapper import MapperSettings

    settings = MapperSettings(size_cm=10000.0, origin_cm=(-4000.0, 4000.0))
    win = make_window(tmp, settings=settings)
    win.open_log(log)
    run_for(app, 60, lambda: win.replay_controls.n_scans > 0)
    win.replay_controls.set_speed(None)
    win.toggle_play()
    run_for(app, 60, lambda: win.snapshot is not None and win.snapshot.shape == (2001, 2001)
            and win.snapshot.scan_index > 50)
    frames = []
    win.snapshot_drawn.connect(lambda s: frames.append(time.perf_counter()))
    probe = StallProbe()
    gate = gate_watch(win)
    probe.start()
    t0 = time.perf_counter()
    k0 = win.snapshot.scan_index
    run_for(app, seconds, lambda: win.snapshot.scan_index >= win.replay_controls.n_scans)
    dt = time.perf_counter() - t0
    r = probe.stop()
    k1 = win.snapshot.scan_index
    print("Display with a 2001 x 2001 map (100 m at 5 cm), replaying as fast as possible "
          "(goal >= 35 frames/s)")
    print(f"  {len(frames) / dt:5.1f} map frames/s drawn while mapping {(k1 - k0) / dt:.0f} scans/s; "
          f"stall probe {fmt(r)}; {gate()}")
    win.close()


def make_long_log(tmp: Path, n_scans: int = 10000) -> Path:
    log = tmp / "long.irlog"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "irmap_gui.cli", "simulate", "--log", str(log),
                    "--scans", str(n_scans), "--quiet", "--overwrite"], check=True)
    print(f"(a {n_scans}-scan log of the lecture room made in {time.perf_counter() - t0:.1f} s)")
    return log


def bench_seek(app, tmp: Path, log: Path, n_seeks: int = 8) -> None:
    win = make_window(tmp)
    win.open_log(log)
    run_for(app, 120, lambda: win.replay_controls.n_scans > 0)
    n = win.replay_controls.n_scans
    t0 = time.perf_counter()
    win.seek(n)  # the first pass maps every scan and lays the checkpoints
    run_for(app, 600, lambda: win.snapshot is not None and win.snapshot.scan_index == n)
    t_first = time.perf_counter() - t0
    rng = random.Random(1)
    times = []
    probe = StallProbe()
    probe.start()
    for _ in range(n_seeks):
        k = rng.randrange(0, n)
        t0 = time.perf_counter()
        win.seek(k)
        run_for(app, 30, lambda: win.snapshot is not None and win.snapshot.scan_index == k)
        times.append(time.perf_counter() - t0)
    r = probe.stop()
    pl = win.worker.pipeline
    print(f"Seek in a {n}-scan log with checkpoints (goal < 0.5 s)")
    print(f"  first pass (maps all, lays {len(pl.checkpoint_positions)} "
          f"checkpoints every {pl.checkpoint_interval} scans, {pl.checkpoint_bytes / 2**20:.0f} MB) {t_first:.1f} s")
    print(f"  random seeks: median {np.median(times) * 1000:.0f} ms, max {max(times) * 1000:.0f} ms "
          f"over {len(times)}; stall probe {fmt(r)}")
    win.close()


def bench_loop_closure(app, tmp: Path) -> None:
    global POSE
    log = tmp / "ring.irlog"
    subprocess.run([sys.executable, "-m", "irmap_gui.cli", "simulate", "--world", "loop_ring", "--log", str(log),
                    "--scans", "1200", "--seed", "7", "--odom-scale", "0.02", "--odom-drift", "1",
                    "--quiet", "--overwrite"], check=True)
    pose, POSE = POSE, "slam"
    try:
        win = make_window(tmp)
    finally:
        POSE = pose
    win.open_log(log)
    run_for(app, 120, lambda: win.replay_controls.n_scans > 0)
    n = win.replay_controls.n_scans
    pl = win.worker.pipeline
    probe = StallProbe()
    t0 = time.perf_counter()
    win.seek(n)
    run_for(app, 900, lambda: pl.optimising)
    t_map = time.perf_counter() - t0
    probe.start()
    t0 = time.perf_counter()
    def said(text):
        return any(text in m for _, m in win.message_log.messages())

    run_for(app, 900, lambda: said("re-mapping with the optimised poses"))
    t_opt = time.perf_counter() - t0
    r_opt = probe.stop()
    probe.start()
    t0 = time.perf_counter()
    run_for(app, 900, lambda: not pl.optimising and pl.idle and pl.position == n
            and win.snapshot.scan_index == n)
    t_remap = time.perf_counter() - t0
    r_remap = probe.stop()
    stage = pl.pose_stage
    print(f"Loop closure (slam) on a {n}-scan drifting run round the corridor ring "
          f"(matched in {t_map:.1f} s; {stage.stats.loop_closures} closures)")
    print(f"  while optimising ({t_opt:.1f} s, a thread and a child process): {fmt(r_opt)}")
    print(f"  while re-mapping with the optimised poses ({t_remap:.1f} s):  {fmt(r_remap)}")
    win.close()


def bench_startup(runs: int = 3) -> None:
    env = dict(os.environ, IRMAP_GUI_TIMING="1")
    print("Time to a visible window (fresh process; the first run warms numba's cache; goal < 2 s)")
    for i in range(runs):
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-m", "irmap_gui.ui.app", "--quit-after", "0"],
                             env=env, capture_output=True, text=True, timeout=120)
        wall = time.perf_counter() - t0
        line = [ln for ln in out.stderr.splitlines() if "window visible" in ln]
        print(f"  run {i + 1}: {line[0].split(': ', 1)[1] if line else '?'} "
              f"(process start to exit {wall:.2f} s)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="length of each measured phase")
    ap.add_argument("--skip-startup", action="store_true")
    ap.add_argument("--skip-seek", action="store_true")
    ap.add_argument("--log", type=Path, help="replay this log (default: make a 10,000-scan one)")
    ap.add_argument("--pose", default="odometry", choices=("odometry", "match", "slam"),
                    help="pose setting of every window (default odometry)")
    ap.add_argument("--loop-closure", action="store_true",
                    help="also probe the GUI thread while a loop-closure optimisation runs")
    ap.add_argument("--only-loop-closure", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    global POSE
    POSE = args.pose
    print(f"(pose: {POSE})")

    from PySide6.QtWidgets import QApplication

    from irmap_gui.ui.process import setup_process

    app = QApplication.instance() or QApplication([])
    setup_process(freeze_program=True)  # as irmap-gui does
    with tempfile.TemporaryDirectory(prefix="irmap-bench-") as d:
        tmp = Path(d)
        os.environ["IRMAP_RECORDINGS_DIR"] = str(tmp / "recordings")
        if args.loop_closure or args.only_loop_closure:
            bench_loop_closure(app, tmp)
        if args.only_loop_closure:
            return 0
        log = args.log if args.log is not None else make_long_log(tmp)
        bench_stalls(app, tmp, log, args.seconds)
        bench_display(app, tmp, log, args.seconds)
        if not args.skip_seek:
            bench_seek(app, tmp, log)
    if not args.skip_startup:
        bench_startup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
