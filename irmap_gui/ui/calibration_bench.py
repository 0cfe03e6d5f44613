"""Benchmark of the calibration wizard on the virtual rig (prints figures).

Runs the wizard offscreen through a whole plan, unattended, and prints how
long collection and training took and how long the GUI thread went without
serving its event loop (the longest gap between ticks of a 10 ms timer): the
wizard must never block the GUI thread.

    QT_QPA_PLATFORM=offscreen python -m irmap_gui.ui.calibration_bench [--scans N] [--step CM]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=200, help="readings per station (200)")
    parser.add_argument("--step", type=float, default=10.0, help="station step, cm (10)")
    parser.add_argument("--restarts", type=int, default=8, help="training restarts (8)")
    args = parser.parse_args(argv)
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    os.environ.setdefault("IRMAP_NO_USER_SETTINGS", "1")

    from PySide6.QtCore import QElapsedTimer, QEventLoop, QTimer
    from PySide6.QtWidgets import QApplication

    from irmap_gui.core.calibration import CalibrationPlan
    from irmap_gui.ui.calibration_wizard import CalibrationWizard
    from irmap_gui.ui.settings_store import SettingsStore

    app = QApplication.instance() or QApplication([])
    tmp = Path(tempfile.mkdtemp(prefix="irmap-cal-bench-"))
    stations = []
    d = 10.0
    while d <= 300.0 + 1e-9:
        stations.append(round(d, 3))
        d += args.step
    plan = CalibrationPlan(stations_cm=tuple(stations), scans_per_station=args.scans)
    wiz = CalibrationWizard(settings=SettingsStore(tmp / "settings.ini"),
                            calibrations_dir=tmp / "calibrations", recordings_dir=tmp / "recordings",
                            plan=plan, train_restarts=args.restarts)
    wiz.resize(1120, 820)
    wiz.show()

    gaps = []
    last = [time.perf_counter()]

    def tick():
        now = time.perf_counter()
        gaps.append(now - last[0])
        last[0] = now

    timer = QTimer()
    timer.setInterval(10)
    timer.timeout.connect(tick)
    timer.start()

    def run_until(done, timeout_s=600.0):
        clock = QElapsedTimer()
        clock.start()
        while not done() and clock.elapsed() < timeout_s * 1000:
            app.processEvents(QEventLoop.ProcessEventsFlag.AllEvents, 20)

    wiz.next()
    wiz.next()
    t0 = time.perf_counter()
    gaps.clear()
    last[0] = t0
    wiz.next()
    page = wiz.collect_page
    run_until(lambda: page.state in ("done", "problem", "failed"))
    t_collect = time.perf_counter() - t0
    collect_gaps = sorted(gaps)
    if page.state != "done":
        print(f"collection stopped: {page.state}", file=sys.stderr)
        return 1
    wiz.next()
    gaps.clear()
    last[0] = t1 = time.perf_counter()
    wiz.next()
    run_until(lambda: not wiz.training_page.running)
    t_train = time.perf_counter() - t1
    train_gaps = sorted(gaps)
    result = wiz.training_page.result
    n = len(stations) * args.scans
    for src in wiz.rig_sources:
        src.close()
        src.wait(10.0)
    wiz.reject()

    def pct(g, q):
        return g[min(int(q * len(g)), len(g) - 1)] * 1000 if g else float("nan")

    print(f"plan: {len(stations)} stations x {args.scans} readings = {n} scans")
    print(f"collect (unattended, virtual rig): {t_collect:.2f} s, {n / t_collect:.0f} scans/s, "
          f"{n * 0.16 / t_collect:.0f}x real time")
    print(f"  GUI event loop gap: median {pct(collect_gaps, 0.5):.1f} ms, "
          f"99th percentile {pct(collect_gaps, 0.99):.1f} ms, max {pct(collect_gaps, 1.0):.1f} ms")
    if result is not None:
        print(f"training: {t_train:.2f} s wall ({result.seconds:.2f} s in the worker), "
              f"{result.restarts_run} restarts, converged={result.converged}, "
              f"RMS {result.rms_m * 1000:.2f} mm")
    print(f"  GUI event loop gap: median {pct(train_gaps, 0.5):.1f} ms, "
          f"99th percentile {pct(train_gaps, 0.99):.1f} ms, max {pct(train_gaps, 1.0):.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
