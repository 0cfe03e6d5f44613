#!/usr/bin/env python3
"""Regenerate ``sample_logs/``: the virtual robot's runs and each world's ground truth.

    python tools/make_sample_logs.py [--out sample_logs]

Everything is deterministic (fixed seeds, simulated host clock): running it
again gives the same bytes. See ``sample_logs/README.md``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from irmap_gui.pipeline.offline import load_scans  # noqa: E402
from irmap_gui.commands.simulate import record_calibration_run, record_path_run  # noqa: E402
from irmap_gui.core.mapper import MapperSettings  # noqa: E402
from irmap_gui.device.world import World, ground_truth  # noqa: E402
from irmap_gui.core.spec import PB9_01  # noqa: E402

#: Seeds of the sample runs. The hold-out calibration has its own seed, so its
#: noise is independent of the training run's.
SEED_LECTURE_ROOM = 1
SEED_CALIBRATION = 2
SEED_HOLDOUT = 3


def truth_png(truth, path: Path) -> None:
    """A picture of the ground truth: occupied black, observable red, explored light, free white."""
    from PIL import Image

    rgb = np.full(truth.shape + (3,), 150, dtype=np.uint8)  # outside the world: grey
    rgb[truth.free] = (235, 235, 235)
    rgb[truth.visible & truth.free] = (255, 255, 255)
    rgb[truth.occupied] = (20, 20, 20)
    rgb[truth.observable] = (210, 30, 30)
    Image.fromarray(rgb, "RGB").save(path, optimize=True)


def world_figure(world: World, path: Path, poses=None) -> None:
    """The floorplan as the paper's Fig. 9 would show it: surfaces, regions, the run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    matplotlib.rcParams["svg.hashsalt"] = "irmap"  # reproducible output
    fig, ax = plt.subplots(figsize=(8, 6.2), dpi=100)
    for poly in world.solids:
        ax.add_patch(Polygon(poly, closed=True, facecolor="0.25", edgecolor="none"))
    for (x1, y1, x2, y2), g in zip(world.segments, world.glossy):
        ax.plot([x1, x2], [y1, y2], color="#1f77b4" if g else "black", lw=2.5 if g else 1.0)
    for name, poly in world.regions.items():
        if name in ("interior", "room"):
            continue
        ax.add_patch(Polygon(poly, closed=True, fill=False, edgecolor="#d62728", ls="--", lw=1.2))
        cx, cy = poly[:, 0].mean(), poly[:, 1].max()
        ax.text(cx, cy + 8, name, color="#d62728", ha="center", va="bottom", fontsize=13, weight="bold")
    if poses:
        xy = np.array([(p.x_cm, p.y_cm) for p in poses])
        ax.plot(xy[:, 0], xy[:, 1], color="#2ca02c", lw=1.5, label=f"path of the {len(xy)} scans")
        ax.plot(*xy[0], "o", color="#2ca02c", ms=7, label="start and end at C (330, -330)")
    ax.plot([], [], color="#1f77b4", lw=2.5, label="glossy surface (cabinet B)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    ax.set_title(f"world {world.name}")
    ax.legend(loc="lower left", fontsize=9)
    ax.grid(True, color="0.9", lw=0.5)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)


def make_truth(world: World, log: Path, out: Path, quiet: bool) -> None:
    settings = MapperSettings()  # the default grid: 351 x 351 cells of 5 cm, cell (0, 0) at (0, 0)
    n = settings.grid_cells
    ox, oy = settings.origin_cm
    poses = [s.pose for s in load_scans(log, PB9_01)[0]]
    truth = ground_truth(world, poses, n, n, settings.cell_cm, ox, oy)
    truth.save(out / f"{world.name}.truth.npz")
    if world.path:
        world_figure(world, out / f"{world.name}.world.png", poses)
    truth_png(truth, out / f"{world.name}.truth.png")
    if not quiet:
        print(f"{world.name}: {int(truth.occupied.sum())} occupied cells, "
              f"{int(truth.observable.sum())} observable, {int(truth.visible.sum())} explored", file=sys.stderr)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "sample_logs"), help="output folder (default sample_logs/)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    room = World.load("lecture_room")
    rig = World.load("calibration_rig")
    record_path_run(out / "lecture_room.irlog", room, room.scans or 635, seed=SEED_LECTURE_ROOM,
                    overwrite=True, quiet=args.quiet)
    record_calibration_run(out / "calibration.irlog", rig, [float(d) for d in range(10, 301, 10)], 200,
                           seed=SEED_CALIBRATION, overwrite=True, quiet=args.quiet)
    record_calibration_run(out / "calibration_holdout.irlog", rig, [float(d) for d in range(15, 296, 10)],
                           200, seed=SEED_HOLDOUT, overwrite=True, quiet=args.quiet)
    make_truth(room, out / "lecture_room.irlog", out, args.quiet)
    make_truth(rig, out / "calibration.irlog", out, args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
