"""Benchmark of sessions and exports on the bundled paper run (prints figures).

    python tests/store/bench_store.py [--repeat N]

Maps ``sample_logs/lecture_room.irlog`` (635 scans), then times saving and
loading the session and each export. Not a test: timings depend on the machine.
"""

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.spec import PB9_01
from irmap_gui.store import export_csv, export_mcap, export_png, export_ros
from irmap_gui.store.session import load_session, save_session, scans_from_log, session_from_run

LOG = Path(__file__).resolve().parents[2] / "sample_logs" / "lecture_room.irlog"


def timed(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    scans, _ = scans_from_log(LOG.read_bytes())
    mapper = Mapper(MapperSettings(), spec=PB9_01)
    mapped = [s for s in scans if s.pose is not None]
    for s in mapped:
        mapper.step(s.pose, s.ranges_cm)
    session = session_from_run(LOG, mapper, mapped)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        p = tmp / "paper.irmap"
        rows = [
            ("save_session", lambda: save_session(p, session)),
            ("load_session", lambda: load_session(p)),
            ("decode scans from the stored log", lambda: session.scans()),
            ("export PNG (colour)", lambda: export_png.export_png(tmp / "m.png", session)),
            ("export PNG (grey)", lambda: export_png.export_png_gray(tmp / "g.png", session)),
            ("export ROS trinary", lambda: export_ros.export_session_ros(tmp / "ros", session)),
            ("export ROS scale", lambda: export_ros.export_session_ros(tmp / "ros2", session,
                                                                       mode="scale")),
            ("export CSV (scans given)", lambda: export_csv.export_csv(tmp / "csv", session,
                                                                      scans=scans)),
            ("export MCAP (scans given)", lambda: export_mcap.export_mcap(tmp / "r.mcap", session,
                                                                         scans=scans)),
        ]
        save_session(p, session)
        print(f"paper run: {len(scans)} scans, map {session.shape[0]} x {session.shape[1]}, "
              f"log {len(session.log_bytes) / 1e6:.2f} MB")
        for name, fn in rows:
            med, best = timed(fn, args.repeat)
            print(f"{name:36s} median {med * 1000:8.1f} ms   best {best * 1000:8.1f} ms")
        print(f"session file {p.stat().st_size / 1e6:.2f} MB, "
              f"MCAP {(tmp / 'r.mcap').stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
