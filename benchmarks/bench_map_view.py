"""How fast the map view draws: ms per snapshot + repaint, and frames/s.

Run::

    QT_QPA_PLATFORM=offscreen python benchmarks/bench_map_view.py [--frames 120] [--size 1280x900]

Cases (each a real offscreen window, repainted synchronously after every
snapshot so the figure is snapshot handling *and* drawing):

- ``small``: a robot driving across the map; each frame changes the
  bounding box of three consecutive 121 x 121 local windows (what three scans
  between two 30 Hz pulls touch), follow mode on, trajectory and scan points
  updated;
- ``zoomed-out``: the same with the whole grid in view, so the view draws a
  pooled level (L = level) and keeps it current region by region;
- ``spread``: three 121 x 121 windows far apart, so the one changed region
  is a large bounding box (a worst case for a single-rectangle region);
- ``skipped``: every other version reaches the view, so it finds what
  changed by comparing with the last snapshot it drew;
- ``grow``: the grid grows by 64 cells on two sides (``grid_changed``, the
  old grid inside the new one): old colours are kept, the margins and the
  cells that differ are recoloured;
- ``rebuild``: a grid in a new frame every frame, full recolour.

Grids: 351 x 351 (the paper's 17.5 m at 5 cm) and 2001 x 2001 (100 m at 5 cm).
Snapshots are prepared before the clock starts: building them is the
mapper's cost, not the view's. Figures are medians over the frames (and the
95th percentile); timings on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import numpy as np  # noqa: E402
from PySide6 import QtWidgets  # noqa: E402

from irmap_gui.core.scan import Pose  # noqa: E402
from irmap_gui.core.snapshot import MapSnapshot  # noqa: E402
from irmap_gui.ui.map_view import MapView  # noqa: E402

LOCAL = 121
CELL = 5.0


def _readonly(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.setflags(write=False)  # MapSnapshot keeps read-only arrays without copying
    return v


def _frozen_copy(a: np.ndarray) -> np.ndarray:
    c = a.copy()
    c.setflags(write=False)
    return c


def _window(centre_rc, shape):
    r, c = centre_rc
    h = LOCAL // 2
    return (max(r - h, 0), min(r + h + 1, shape[0]), max(c - h, 0), min(c + h + 1, shape[1]))


def _union(regions):
    return (min(r[0] for r in regions), max(r[1] for r in regions),
            min(r[2] for r in regions), max(r[3] for r in regions))


def _frames(n_cells: int, frames: int, case: str, rng):
    """Yield snapshots to draw, one per frame (made outside the timed part)."""
    shape = (n_cells, n_cells)
    L = np.zeros(shape)
    counts = np.zeros(shape, np.uint32)
    traj = []
    version = 1
    start = np.array([n_cells // 4, n_cells // 4], float)
    step_cells = 0.6  # ~3 cm per scan at 5 cm cells (18 cm/s, 160 ms scans)
    for f in range(frames):
        base = start + np.array([0.35, 1.0]) * step_cells * 3 * f
        base = np.mod(base, n_cells - 2 * LOCAL) + LOCAL
        path = [(int(base[0] + k * 0.2), int(base[1] + k * step_cells)) for k in range(3)]
        if case == "spread":
            # the robot drives as before; the changed windows are far apart
            centres = [(int(rng.integers(LOCAL, n_cells - LOCAL)),
                        int(rng.integers(LOCAL, n_cells - LOCAL))) for _ in range(3)]
        else:
            centres = path
        regions = [_window(c, shape) for c in centres]
        for r0, r1, c0, c1 in regions:
            L[r0:r1, c0:c1] += rng.normal(0.0, 0.3, (r1 - r0, c1 - c0))
            counts[r0:r1, c0:c1] += 1
        rc = path[-1]
        x, y = rc[1] * CELL, -rc[0] * CELL
        traj.append((x, y))
        pts = np.column_stack([x + 200 * np.cos(np.linspace(-1.4, 1.4, 91)),
                               y + 200 * np.sin(np.linspace(-1.4, 1.4, 91))])
        version += 2 if case == "skipped" else 1
        grid_changed = case == "rebuild"
        x0 = -CELL * f if grid_changed else 0.0  # a rebuilt grid in a new frame
        if case == "skipped":
            # frozen copies (the view compares with the snapshot it drew);
            # read-only views of a live array would make it recolour everything
            arrays = (_frozen_copy(L), _frozen_copy(counts))
        else:
            arrays = (_readonly(L), _readonly(counts))
        yield MapSnapshot(
            version=version, scan_index=3 * f, log_odds=arrays[0], counts=arrays[1],
            cell_cm=CELL, x0_cm=x0, y0_cm=0.0, changed=_union(regions), grid_changed=grid_changed,
            pose=Pose(x, y, 0.3), trajectory=np.array(traj), scan_points=pts)


def _bench(view: MapView, app, snaps, whole: bool = False) -> tuple[list[float], MapSnapshot]:
    first = next(snaps)
    view.set_snapshot(first)
    if whole:
        h, w = first.shape
        view.view_box.setRange(xRange=(0, w * CELL), yRange=(-h * CELL, 0), padding=0)
    view.set_follow(True)
    app.processEvents()
    times = []
    snap = None
    for snap in snaps:
        t0 = time.perf_counter()
        view.set_snapshot(snap)
        t1 = time.perf_counter()
        view.graphics.viewport().repaint()
        t2 = time.perf_counter()
        times.append((t2 - t0, t1 - t0, t2 - t1))
    app.processEvents()
    return times, snap


def _bench_growth(view: MapView, app, n_cells: int, frames: int, rng):
    """Time only the snapshots in which the grid grows by 64 cells left and top."""
    block = 64
    small_shape = (n_cells - block, n_cells - block)
    L_small = rng.normal(0.0, 1.0, small_shape)
    c_small = np.ones(small_shape, np.uint32)
    L_big = np.zeros((n_cells, n_cells))
    c_big = np.zeros((n_cells, n_cells), np.uint32)
    L_big[block:, block:] = L_small
    c_big[block:, block:] = c_small
    r0 = small_shape[0] // 2
    L_big[block + r0:block + r0 + LOCAL, block:block + LOCAL] += 0.5  # the step that grew it
    pose = Pose(100.0, -100.0, 0.0)
    small = MapSnapshot(version=1, scan_index=1, log_odds=L_small, counts=c_small, cell_cm=CELL,
                        x0_cm=0.0, y0_cm=0.0, pose=pose)
    times = []
    version = 1
    for _ in range(frames):
        small = MapSnapshot(**{**small.__dict__, "version": version})
        view.set_snapshot(small)  # untimed: back to the small grid (a rebuild)
        big = MapSnapshot(version=version + 1, scan_index=version + 1, log_odds=L_big, counts=c_big,
                          cell_cm=CELL, x0_cm=-block * CELL, y0_cm=block * CELL, pose=pose,
                          changed=(0, n_cells, 0, n_cells), grid_changed=True)
        version += 2
        t0 = time.perf_counter()
        view.set_snapshot(big)
        t1 = time.perf_counter()
        view.graphics.viewport().repaint()
        t2 = time.perf_counter()
        assert view.last_update[0] == "grow"
        times.append((t2 - t0, t1 - t0, t2 - t1))
    return times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--size", default="1280x900", help="window size, WxH pixels")
    parser.add_argument("--grids", default="351,2001", help="grid sizes (cells per side)")
    args = parser.parse_args(argv)
    w, h = (int(v) for v in args.size.lower().split("x"))

    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    print(f"map view, window {w}x{h}, {args.frames} frames per case; ms per set_snapshot + repaint"
          " (snapshot / paint: the medians of each part)")
    print(f"{'grid':>11} {'case':>8} {'region':>11} {'median':>8} {'p95':>8} {'fps':>7}"
          f" {'snapshot':>9} {'paint':>7}")
    for n in (int(v) for v in args.grids.split(",")):
        for case in ("small", "zoomed-out", "spread", "skipped", "grow", "rebuild"):
            frames = args.frames if case not in ("grow", "rebuild") else max(5, args.frames // 10)
            rng = np.random.default_rng(0)
            view = MapView()
            view.resize(w, h)
            view.show()
            app.processEvents()
            view.view_box.setRange(xRange=(0, 1500), yRange=(-1100, 0), padding=0)
            if case == "grow":
                times = _bench_growth(view, app, n, frames, rng)
                last = None
            else:
                # "zoomed-out": the "small" changes with the whole grid in view,
                # drawn from a pooled level
                times, last = _bench(view, app, _frames(n, frames + 1, case, rng),
                                     whole=case == "zoomed-out")
            total = [t[0] for t in times]
            med = statistics.median(total) * 1e3
            p95 = sorted(total)[int(0.95 * (len(total) - 1))] * 1e3
            med_snap = statistics.median(t[1] for t in times) * 1e3
            med_paint = statistics.median(t[2] for t in times) * 1e3
            if case == "skipped":
                region = "diff"
            elif case == "grow":
                region = "+64 rows/cols"
            elif case == "rebuild":
                region = f"{n}x{n}"
            elif case == "zoomed-out":
                r = last.changed
                region = f"{r[1] - r[0]}x{r[3] - r[2]} L{view.display_level}"
            else:
                r = last.changed
                region = f"{r[1] - r[0]}x{r[3] - r[2]}"
            print(f"{n:>5}x{n:<5} {case:>8} {region:>11} {med:8.2f} {p95:8.2f} {1e3 / med:7.1f}"
                  f" {med_snap:9.2f} {med_paint:7.2f}")
            view.close()
            view.deleteLater()
            app.processEvents()
    _bench_scan_view(app, args.frames)
    return 0


def _bench_scan_view(app, frames: int) -> None:
    from irmap_gui.core.corrector import PAPER_CORRECTOR
    from irmap_gui.core.spec import PB9_01
    from irmap_gui.ui.scan_view import ScanView

    rng = np.random.default_rng(0)
    angles = PB9_01.beam_angles_rad
    view = ScanView()
    view.resize(640, 480)
    view.show()
    app.processEvents()
    times = []
    for _ in range(frames):
        raw = rng.uniform(10.0, 320.0, angles.size)
        raw[rng.random(angles.size) < 0.1] = np.nan
        corrected = PAPER_CORRECTOR.correct_cm(raw)
        t0 = time.perf_counter()
        view.set_scan(raw, corrected, angles)
        view.polar_widget.viewport().repaint()
        times.append(time.perf_counter() - t0)
    med = statistics.median(times) * 1e3
    print(f"scan view 640x480, 91 beams: {med:.2f} ms per set_scan + repaint ({1e3 / med:.0f} /s)")
    view.close()


if __name__ == "__main__":
    raise SystemExit(main())
