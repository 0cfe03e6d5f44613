"""Map updates from the pipeline to the GUI: changed-region patches and the GUI's mirror.

Why patches and not whole grids: a 2001 x 2001 log-odds grid is 32 MB; copying
it for every frame would eat the 35 frames/s goal. The pipeline copies only
the region changed since the GUI last took its one-slot mailbox
(:meth:`irmap_gui.pipeline.Pipeline.take_patch`), and the GUI applies it to
its own mirror (:class:`MapMirror`), from which the views' snapshots are made.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from irmap_gui.core.scan import Pose
from irmap_gui.core.snapshot import MapSnapshot


@dataclass(frozen=True, eq=False)
class MapPatch:
    """What changed in the map since the GUI last took the mailbox.

    Attributes
    ----------
    version : int
        Increases with every patch of a pipeline.
    scan_index : int
        Scans mapped (the map holds scans ``[0, scan_index)``).
    region : tuple (row0, row1, col0, col1)
        Half-open block of the grid that ``log_odds`` and ``counts`` hold.
    log_odds : (row1 - row0, col1 - col0) ndarray of float64
    counts : (row1 - row0, col1 - col0) ndarray of uint32
    grid_shape : tuple (H, W)
    cell_cm, x0_cm, y0_cm : float
        Grid frame (see :class:`irmap_gui.core.snapshot.MapSnapshot`).
    grid_changed : bool
        The grid was rebuilt, restored or grew: ``region`` is the whole grid.
    """

    version: int
    scan_index: int
    region: tuple
    log_odds: np.ndarray
    counts: np.ndarray
    grid_shape: tuple
    cell_cm: float
    x0_cm: float
    y0_cm: float
    grid_changed: bool
    pose: Pose | None = None
    trajectory: np.ndarray | None = None
    scan_points: np.ndarray | None = None
    raw_ranges_cm: np.ndarray | None = None
    corrected_ranges_cm: np.ndarray | None = None
    local_region: tuple | None = None
    local_log_odds: np.ndarray | None = None
    odometry_trajectory: np.ndarray | None = None


def _readonly_view(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.setflags(write=False)
    return v


class MapMirror:
    """The GUI-side copy of the pipeline's grid, kept current by patches.

    The snapshots it makes share its arrays as read-only views: they are valid
    until the next :meth:`apply` (the views copy what they draw at once).
    :meth:`frozen` gives an independent snapshot to keep (export, save).
    """

    def __init__(self):
        self.log_odds = np.zeros((0, 0))
        self.counts = np.zeros((0, 0), dtype=np.uint32)
        self.snapshot: MapSnapshot | None = None
        # the views trust ``changed`` only between consecutive versions, and
        # every patch covers all changes since the previous one: so count here
        self.version = 0

    def apply(self, patch: MapPatch) -> MapSnapshot:
        r0, r1, c0, c1 = patch.region
        if patch.grid_changed or self.log_odds.shape != tuple(patch.grid_shape):
            self.log_odds = np.array(patch.log_odds, dtype=np.float64, copy=True)
            self.counts = np.array(patch.counts, dtype=np.uint32, copy=True)
        else:
            self.log_odds[r0:r1, c0:c1] = patch.log_odds
            self.counts[r0:r1, c0:c1] = patch.counts
        self.version += 1
        self.snapshot = MapSnapshot(
            version=self.version,
            scan_index=patch.scan_index,
            log_odds=_readonly_view(self.log_odds),
            counts=_readonly_view(self.counts),
            cell_cm=patch.cell_cm,
            x0_cm=patch.x0_cm,
            y0_cm=patch.y0_cm,
            changed=tuple(int(v) for v in patch.region),
            grid_changed=bool(patch.grid_changed),
            pose=patch.pose,
            trajectory=patch.trajectory if patch.trajectory is not None else np.zeros((0, 2)),
            scan_points=patch.scan_points if patch.scan_points is not None else np.zeros((0, 2)),
            raw_ranges_cm=patch.raw_ranges_cm,
            corrected_ranges_cm=patch.corrected_ranges_cm,
            local_region=patch.local_region,
            odometry_trajectory=patch.odometry_trajectory,
            local_log_odds=patch.local_log_odds,
        )
        return self.snapshot

    def frozen(self) -> MapSnapshot | None:
        """An independent copy of the newest snapshot, safe to keep."""
        s = self.snapshot
        if s is None:
            return None
        return replace(s, log_odds=self.log_odds.copy(), counts=self.counts.copy())


def region_tuple(region) -> tuple:
    if hasattr(region, "row0"):
        return (int(region.row0), int(region.row1), int(region.col0), int(region.col1))
    r = tuple(int(v) for v in region)
    return r


def local_map(mapper):
    """The mapper's last local map (evidence of the newest scan): (region, values)."""
    try:
        region, values = mapper.local_map()
    except (AttributeError, TypeError, ValueError):
        return None, None
    if region is None or values is None:
        return None, None
    return region_tuple(region), np.asarray(values, dtype=float)
