"""Peak memory of loading and replaying each log format, against the goal 2 x the file + 200 MB.

:func:`make_files` writes a file of about ``mb`` MB in each format the app
opens (an irlog, a session holding it, a CARMEN log, a ROS 2 bag, an MCAP
file), made directly from wire frames or messages so that a large one takes
seconds, not a simulated run's minutes. :func:`memory_probe` loads and
replays each in a fresh process (``open_log_source`` and every scan; for a
session, ``load_session`` and then its log as the app replays it) and reads
the process's peak resident memory (``VmHWM``), imports included.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from irmap_gui.core.spec import PB9_01

ROOT = Path(__file__).resolve().parents[2]

#: Bytes a scan takes in each format, roughly (to size the files).
_BYTES_PER_SCAN = {"irlog": 640, "carmen": 1300, "bag": 1150, "mcap": 1150}


def _irlog(path: Path, n: int, rng) -> Path:
    from irmap_gui.device import protocol as P
    from irmap_gui.store.recorder import Recorder

    rec = Recorder(path, meta={"source": "memory probe"}, marker=False, overwrite=True)
    t = 1767225600.0
    rec.rx(P.encode_identity(), t)
    base = rng.integers(200, 5000, size=(64, 91))
    for i in range(n):
        t += 0.16
        th = (i * 0.01) % (2 * np.pi)
        rec.rx(P.encode_odometry(i * 160, int(3300 + 100 * np.cos(th)), int(-3300 + 100 * np.sin(th)),
                                 int(np.degrees(th) * 1000), i, i), t)
        rec.rx(P.encode_scan(i, i * 160, base[i % 64].tolist()), t + 0.001)
    rec.close()
    return path


def _run(n: int):
    sys.path.insert(0, str(ROOT / "tests" / "store"))
    import readers_data as rd

    small = rd.simulated_run(32, seed=1)
    k = -(-n // len(small.t_s))
    t = np.concatenate([small.t_s + j * 0.2 * len(small.t_s) for j in range(k)])[:n]
    ranges = np.tile(small.ranges_m, (k, 1))[:n]
    # a few mm of noise, as a real scanner's: tiled scans alone would compress to nothing
    noise = np.random.default_rng(n).integers(-5, 6, size=ranges.shape) / 1000.0
    ranges = np.where(ranges < 80.0, np.round(ranges + noise, 3), ranges)
    return rd, rd.Run(t, np.tile(small.poses, (k, 1))[:n], ranges)


def make_files(tmp: Path, mb: float) -> dict[str, Path]:
    """One file of about ``mb`` MB per format (the bag is a folder)."""
    from irmap_gui.core.mapper import Mapper
    from irmap_gui.store.session import save_session, session_from_run

    tmp.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    out = {}
    n = int(mb * 2**20 / _BYTES_PER_SCAN["irlog"])
    out["irlog"] = _irlog(tmp / "big.irlog", n, rng)
    traj = np.column_stack([np.arange(n) * 0.16, np.zeros(n), np.zeros(n), np.zeros(n)])
    out["session"] = save_session(tmp / "big.irmap", session_from_run(out["irlog"], Mapper(spec=PB9_01), traj))
    rd, run = _run(int(mb * 2**20 / _BYTES_PER_SCAN["carmen"]))
    with open(tmp / "big.log", "w", encoding="ascii") as f:
        for line in rd.carmen_lines(run):
            f.write(line + "\n")
    out["CARMEN"] = tmp / "big.log"
    rd, run = _run(int(mb * 2**20 / _BYTES_PER_SCAN["bag"]))
    out["ROS 2 bag"] = rd.write_bag(tmp / "big_bag", run)
    out["MCAP"] = rd.write_mcap(tmp / "big.mcap", run)
    return out


def size_on_disk(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


_CHILD = """
import json, sys, tempfile
from pathlib import Path
def hwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
from irmap_gui.core.spec import PB9_01
from irmap_gui.pipeline.sources import open_log_source
from irmap_gui.store.session import load_session
import irmap_gui.store.readers.rosbag, irmap_gui.store.readers.mcap_reader  # noqa: F401
before = hwm()
path = Path(sys.argv[1])
n = 0
if sys.argv[2] == "session":
    s = load_session(path)
    log = Path(tempfile.mkdtemp()) / "session.irlog"
    log.write_bytes(s.log_bytes)  # as the app does: the log replayed from a file
    del s
    path = log
src = open_log_source(path, PB9_01)
for scan in src.iter_scans():
    n += 1
print(json.dumps({"baseline_rss": before, "peak_rss": hwm(), "scans": n}))
"""


def memory_probe(files: dict[str, Path]) -> list[dict]:
    """Load and replay each file in a fresh process; one dict of figures per format."""
    rows = []
    for fmt, path in files.items():
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-c", _CHILD, str(path), fmt], capture_output=True,
                           text=True, cwd=str(ROOT))
        size = size_on_disk(path)
        row = {"format": fmt, "file_bytes": size, "goal_bytes": 2 * size + (200 << 20),
               "seconds": time.perf_counter() - t0}
        if r.returncode != 0:
            row.update(unhandled=1, error=r.stderr[-400:])
        else:
            row.update(unhandled=0, **json.loads(r.stdout.strip().splitlines()[-1]))
        rows.append(row)
    return rows
