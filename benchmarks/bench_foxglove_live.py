"""Serve-to-Foxglove benchmark: the cost of publishing, and the window's GUI thread while serving.

    QT_QPA_PLATFORM=offscreen python benchmarks/bench_foxglove_live.py [--seconds S]

Prints figures; asserts nothing (speed depends on the machine).

- **Publish**: :meth:`LiveFoxglove.publish` of a new map with a client
  subscribed to ``/map`` (probability, float32 rows, the SDK's encoding and
  queueing), for a 351 x 351 and a 2001 x 2001 grid. In the window this runs
  on the publishing thread, not on the GUI thread.
- **Window**: a 2001 x 2001 map replayed as fast as possible, first without
  and then with File ▸ Serve to Foxglove on and a client subscribed to every
  topic (receiving on its own thread): the stall probe of ``bench_gui.py``
  (goal p99 <= 50 ms) and the map frames drawn per second.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from bench_gui import REPO, SAMPLE, StallProbe, fmt, make_window, run_for  # noqa: E402


def _client_module():
    """The minimal RFC 6455 client of the server's tests (no extra package)."""
    spec = importlib.util.spec_from_file_location("_fg_client", REPO / "tests" / "store" / "test_foxglove_live.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _subscribe_all(client, port: int):
    """A client subscribed to every advertised topic; received bytes counted on its own thread."""
    ws = client.MiniWS(port)
    got = client._text_messages(ws, {"serverInfo", "advertise"})
    channels = [c for m in got["advertise"] for c in m["channels"]]
    ws.send_text(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": i, "channelId": c["id"]} for i, c in enumerate(channels)]}))
    counts = {"messages": 0, "bytes": 0}

    def drain():
        try:
            while True:
                op, payload = ws.recv()
                if op == 2:
                    counts["messages"] += 1
                    counts["bytes"] += len(payload)
        except (OSError, AssertionError):
            pass  # closed at the end

    threading.Thread(target=drain, daemon=True).start()
    return ws, counts


def bench_publish(n_runs: int = 10) -> None:
    from irmap_gui.core.scan import Pose
    from irmap_gui.core.snapshot import MapSnapshot
    from irmap_gui.store.foxglove_live import LiveFoxglove

    client = _client_module()
    print("LiveFoxglove.publish of a new map with a /map subscriber (runs on the publishing thread)")
    for n in (351, 2001):
        lo = np.random.default_rng(0).normal(size=(n, n))
        counts = np.ones((n, n), np.uint32)
        live = LiveFoxglove(port=0, map_period_s=0.0).start()
        try:
            ws, _ = _subscribe_all(client, live.port)
            client.wait_until(live.has_clients)
            times = []
            for v in range(1, n_runs + 1):
                snap = MapSnapshot(version=v, scan_index=v, log_odds=lo, counts=counts, cell_cm=5.0,
                                   x0_cm=0.0, y0_cm=0.0, pose=Pose(0.0, 0.0, 0.0))
                t0 = time.perf_counter()
                live.publish(snap)
                times.append(time.perf_counter() - t0)
            ws.close()
        finally:
            live.stop()
        t = np.asarray(times) * 1000.0
        print(f"  {n} x {n}: median {np.median(t):6.1f} ms   max {t.max():6.1f} ms   ({n_runs} maps)")


def bench_window(app, tmp: Path, seconds: float) -> None:
    from irmap_gui.core.mapper import MapperSettings

    client = _client_module()
    settings = MapperSettings(size_cm=10000.0, origin_cm=(-4000.0, 4000.0))
    print("Window, 2001 x 2001 map, replaying as fast as possible (goal p99 <= 50 ms)")
    for serving in (False, True):
        win = make_window(tmp, settings=settings)
        win.open_log(SAMPLE)
        run_for(app, 60, lambda: win.replay_controls.n_scans > 0)
        win.replay_controls.set_speed(None)
        win.replay_controls.loop_button.setChecked(True)
        ws = counts = None
        if serving:
            win.foxglove.server.requested_port = 0  # any free port
            win.act_foxglove.setChecked(True)
            ws, counts = _subscribe_all(client, win.foxglove.server.port)
            run_for(app, 10, win.foxglove.server.has_clients)
        win.toggle_play()
        run_for(app, 60, lambda: win.snapshot is not None and win.snapshot.shape == (2001, 2001)
                and win.snapshot.scan_index > 50)
        frames = []
        win.snapshot_drawn.connect(lambda s: frames.append(time.perf_counter()))
        probe = StallProbe()
        probe.start()
        t0 = time.perf_counter()
        if counts is not None:
            m0, b0 = counts["messages"], counts["bytes"]
        run_for(app, seconds)
        dt = time.perf_counter() - t0
        r = probe.stop()
        line = f"  {'serving, 1 client' if serving else 'not serving      '}: {fmt(r)}   " \
               f"{len(frames) / dt:5.1f} frames/s"
        if counts is not None:
            line += (f"   client got {(counts['messages'] - m0) / dt:.0f} messages/s, "
                     f"{(counts['bytes'] - b0) / dt / 1e6:.1f} MB/s")
            ws.close()
        print(line)
        win.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="length of each window measurement")
    args = ap.parse_args()
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication(sys.argv)
    bench_publish()
    with tempfile.TemporaryDirectory() as d:
        bench_window(app, Path(d), args.seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
