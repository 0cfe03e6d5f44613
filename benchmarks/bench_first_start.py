"""First start of ``irmap-gui --demo``: time to a visible window and to the first map pixels.

    python benchmarks/bench_first_start.py [--runs N] [--quit-after S]

Each run starts ``irmap-gui --demo --quit-after S`` in a fresh process and reads
the app's own JSON status line (the last line of its stdout: ``window_visible_s``,
``first_map_s``, counted from process start). *Cold* runs get an empty
``NUMBA_CACHE_DIR`` each (every kernel compiles); *warm* runs share one that a
first, untimed run filled. Prints the median of the runs and every figure.
Asserts nothing (speed depends on the machine and its load).

Goals (issue 13): window visible <= 2 s; first map <= 10 s cold, <= 3 s warm.
``--compare-with TREE`` alternates each run with another checkout (say the
commit before a change), so both see the same load.

Until the compiled kernels are ready (compiled in a background thread, or
loaded from the cache) the mapper runs the plain numpy ones
(``core/numpy_fallback.py``), and ``--demo`` connects at once: the first map
no longer waits for the compile. Measured on the project's 2-core machine,
alternating with the tree before that change (``--compare-with``), median of
3 (window / first map pixels), at load 3-4: cold 1.5 / 2.3 s (before:
3.5 / 26.2 s), warm 1.2 / 1.9 s (before: 3.0 / 3.9 s); at load 7-9, without the last fix
below: cold
2.8 / 4.9 s (before: 6.3 s / over 40 s), warm 2.5 / 4.0 s (before:
4.9 / 6.2 s). The window now imports no numba and builds its mapper without
a compiled call (before: numba's import, about 1.2 s at load, and the
compiled eq. 2 table loaded or compiled in the GUI thread), and the mapping
thread imports no numba at its first scan either (that held the first map
back 0.5-2 s).

Where a cold compile's time goes (numba's ``numba:compile`` events, an empty
cache, a 2-core machine at load 9), in the background thread now: building
the first ``Mapper`` 2.8 s, its first scan 41 s, of which
``map_scans_kernel`` 38 s inclusive: its own body about 14 s,
``eq12_ratios`` 6.6 s, the two inlined ``_trace_file`` 5.2 s,
``log_array``/``exp_array``/``gauss_array`` 4.5 s, ``trace_beam`` 1.8 s,
``no_return_ratios`` 1.6 s, ``classify_readings`` 1.6 s, ``nn_correct_cm``
1.2 s, ``sensor_poses`` 1.1 s. Every mapping shares that one kernel (the mode
is an argument), so compiling the mode in use first saves nothing.
From the window to the first map (warm, load 8): the virtual robot's link
0.6 s, then the first frame 0.4 s after the first scan.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def start_once(cache_dir: str, quit_after: float, repo: Path = REPO) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, IRMAP_NO_USER_SETTINGS="1")
    env.setdefault("QT_QPA_PLATFORM", "offscreen")
    with tempfile.TemporaryDirectory(prefix="irmap-bench-home-") as home:
        env["XDG_DATA_HOME"] = home  # the demo's recording goes here, not into the user's folder
        env["XDG_CONFIG_HOME"] = home
        # run from the tree's folder: ``-m`` imports that tree's irmap_gui
        out = subprocess.run([sys.executable, "-m", "irmap_gui.ui.app", "--demo",
                              "--quit-after", str(quit_after)],
                             cwd=repo, env=env, capture_output=True, text=True, timeout=quit_after + 300)
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    if out.returncode != 0 or not lines:
        raise SystemExit(f"irmap-gui ({repo}) failed (exit {out.returncode}):\n{out.stderr[-2000:]}")
    return json.loads(lines[-1])


def _median(values):
    got = [v for v in values if v is not None]
    return statistics.median(got) if got else None


def _fmt(v) -> str:
    return "never" if v is None else f"{v:5.2f} s"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="runs of each kind (default 3; the issue asks 5)")
    ap.add_argument("--quit-after", type=float, default=20.0,
                    help="seconds each run lasts after its window is built (default 20; a tree "
                         "that waits for a cold compile needs 60 on a loaded 2-core machine)")
    ap.add_argument("--compare-with", type=Path, metavar="TREE",
                    help="another checkout of the project: its runs alternate with this tree's "
                         "(the same load for both), and both are printed")
    args = ap.parse_args(argv)
    trees = {"this tree": REPO}
    if args.compare_with is not None:
        trees[str(args.compare_with)] = args.compare_with.resolve()
    results = {(t, k): [] for t in trees for k in ("cold", "warm")}
    warm_dirs = {}
    with tempfile.TemporaryDirectory(prefix="irmap-bench-warm-") as warm:
        for i, (t, repo) in enumerate(trees.items()):
            warm_dirs[t] = os.path.join(warm, str(i))
            os.mkdir(warm_dirs[t])
            start_once(warm_dirs[t], args.quit_after, repo)  # fills the warm cache; not timed
        for _ in range(args.runs):
            for t, repo in trees.items():
                with tempfile.TemporaryDirectory(prefix="irmap-bench-cold-") as cold:
                    results[(t, "cold")].append(start_once(cold, args.quit_after, repo))
                results[(t, "warm")].append(start_once(warm_dirs[t], args.quit_after, repo))
    goals = {"cold": 10.0, "warm": 3.0}
    print(f"irmap-gui --demo, median of {args.runs} runs (goals: window <= 2 s; first map <= 10 s "
          "cold, <= 3 s warm)")
    for (t, kind), runs in results.items():
        win = _median([r["window_visible_s"] for r in runs])
        first = _median([r["first_map_s"] for r in runs])
        print(f"  {t + ', ' if len(trees) > 1 else ''}{kind}: window visible {_fmt(win)}   "
              f"first map pixels {_fmt(first)}   (goal {goals[kind]:g} s)")
        print("        each run: " + ", ".join(
            f"{r['window_visible_s']}/{r['first_map_s']}" for r in runs) + "  (window/first map, s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
