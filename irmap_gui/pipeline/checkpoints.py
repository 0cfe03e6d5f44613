"""Map a sequence of scans with checkpoints, so that any scan can be reached fast.

A :class:`CheckpointedMapper` maps the scans of a source (a recorded log or
the scans received so far from a live device) in order, and keeps the
mapper's state every ``interval`` scans. Seeking to scan ``k`` restores the
nearest checkpoint at or before ``k`` and maps the few scans after it, so a
seek anywhere in a 10,000-scan log costs at most ``interval`` steps instead of
``k``. The map after a seek is bit for bit the map of a straight run to ``k``:
a checkpoint is the mapper's complete state, and mapping is deterministic.

Checkpoints are memory-bounded: when they would exceed ``budget_bytes`` every
other one is dropped and the interval doubles.

The :class:`~irmap_gui.pipeline.pipeline.Pipeline` drives it in small slices
(see :meth:`CheckpointedMapper.seek_steps`) so it stays responsive and stoppable.

Poses. With a pose stage (``make_stage``, see
:mod:`irmap_gui.pipeline.pose_stage`) each scan's pose is corrected before it
is mapped. The stage is not checkpointed (its matcher keeps its own map, and a
copy every ``interval`` scans would cost what the mapper's does): it only ever
moves forward, at the *frontier* (the furthest scan mapped since the last
reset), and the pose it gave each scan is kept, three numbers a scan. A seek
back, or a re-map from a checkpoint, maps the kept poses; mapping past the
frontier asks the stage again, which is then exactly where a straight run
would have it. So the map after any seek is still the map of a straight run.
After a loop-closure optimisation (:meth:`CheckpointedMapper.set_poses`) the
kept poses are the optimised ones, and the stage's later poses are carried
into the optimised frame by the correction of the last optimised scan.
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace
from typing import Callable, Iterator

import numpy as np

from irmap_gui.core.mapper import Mapper
from irmap_gui.core.scan import Pose, Scan
from irmap_gui.pipeline.sources import ScanSource


def _state_of(mapper):
    """A complete, independent copy of a mapper's state.

    A :class:`~irmap_gui.core.mapper.Mapper` gives its compact state: only
    the bounding box of the cells mapped so far, so a room mapped into a 100 m
    grid costs a few MB per checkpoint instead of 48 MB and ~0.1 s (time the
    GUI's frames and the mapping itself would wait for). Its arrays are copies
    already, and ``set_state`` copies them in again: no third copy here.
    """
    if isinstance(mapper, Mapper):
        return ("state", mapper.get_state(compact=True))
    get = getattr(mapper, "get_state", None)
    if callable(get):
        return ("state", get())
    return ("object", copy.deepcopy(mapper))


def _state_nbytes(state) -> int:
    kind, value = state
    total = 0
    seen = set()

    def walk(v, depth=0):
        nonlocal total
        if id(v) in seen or depth > 6:
            return
        seen.add(id(v))
        if isinstance(v, np.ndarray):
            total += v.nbytes
        elif isinstance(v, dict):
            for x in v.values():
                walk(x, depth + 1)
        elif isinstance(v, (list, tuple)):
            for x in v:
                walk(x, depth + 1)
        elif hasattr(v, "__dict__"):
            for x in vars(v).values():
                walk(x, depth + 1)

    walk(value)
    return max(total, 1)


def _compose(a, b):
    """The pose ``a ∘ b`` of (x, y, theta) triples."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def _inverse(a):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


class CheckpointedMapper:
    """Maps ``source`` in order; keeps checkpoints for fast seeks.

    Parameters
    ----------
    make_mapper : callable () -> Mapper
        Builds a fresh mapper (the settings and corrector in use).
    source : ScanSource
        The scans; it may grow while mapping (live sessions).
    interval : int
        Scans between checkpoints (doubled when the memory budget is reached).
    budget_bytes : int
        Upper bound of the memory held by checkpoints.
    make_stage : callable (has_odometry: bool) -> PoseStage, or None
        Builds the pose stage, at the first scan (whether the source has
        odometry is known then: does that scan carry a pose). None: the
        scans are mapped at the poses they carry.

    Attributes
    ----------
    mapper : Mapper
        The mapper whose grid holds scans ``[0, position)``.
    position : int
        Number of scans of ``source`` mapped so far.
    grid_replaced : bool
        Set when the mapper was replaced (reset or checkpoint restore) since the
        caller last cleared it: the whole grid must be redrawn.
    failed_scans : int
        Scans whose mapping raised (passed over; :meth:`step` re-raises).
    last_corrected_cm, last_beam_kind : ndarray or None
        What the mapper made of :attr:`last_scan` (its corrected readings and
        the kind of each beam), None when the scan was not mapped (no pose):
        the scan view shows these, so it cannot disagree with the map.
    last_odometry : Pose or None
        The pose :attr:`last_scan` came with from the source (``last_scan``
        carries the corrected one).
    pose_stage : PoseStage or None
        The stage, once the first scan made it.
    pose_failures : int
        Scans the stage failed on (mapped at their odometry pose instead).
    """

    def __init__(self, make_mapper: Callable[[], object], source: ScanSource, *,
                 interval: int = 200, budget_bytes: int = 512 * 2**20, make_stage=None):
        if interval < 1:
            raise ValueError(f"checkpoint interval must be >= 1, got {interval}")
        self._make_mapper = make_mapper
        self.source = source
        self.interval = int(interval)
        self.budget_bytes = int(budget_bytes)
        self.mapper = make_mapper()
        self.position = 0
        self.grid_replaced = True
        self.last_scan: Scan | None = None
        self.last_region = None
        self.last_corrected_cm = None
        self.last_beam_kind = None
        self.failed_scans = 0
        self.last_odometry = None
        self._make_stage = make_stage
        self.pose_stage = None
        self.pose_failures = 0
        self._poses: list = []       # the pose each scan in [0, frontier) was mapped at
        self._carry = None           # stage frame -> optimised frame, after set_poses
        self._checkpoints: dict[int, tuple] = {}
        self._checkpoint_bytes = 0
        self._save_checkpoint()

    # -- state -----------------------------------------------------------
    @property
    def checkpoint_positions(self) -> list[int]:
        return sorted(self._checkpoints)

    @property
    def checkpoint_bytes(self) -> int:
        return self._checkpoint_bytes

    @property
    def frontier(self) -> int:
        """Scans the pose stage has corrected (their poses are kept)."""
        return len(self._poses)

    def mapped_poses(self) -> list:
        """The pose (Pose or None) each scan of ``[0, frontier)`` is mapped at."""
        return [self._pose_at(i) for i in range(len(self._poses))]

    def _pose_at(self, i: int):
        p = self._poses[i]
        if p.__class__ is list:  # optimised, not mapped since (set_poses)
            p = self._poses[i] = Pose(*p)
        return p

    def reset(self, make_mapper: Callable[[], object] | None = None, make_stage=False) -> None:
        """Start again from an empty map (new settings: every checkpoint is stale).

        ``make_stage`` (when given, None included) replaces the stage's
        factory; either way the stage starts again.
        """
        if make_mapper is not None:
            self._make_mapper = make_mapper
        if make_stage is not False:
            self._make_stage = make_stage
        self.pose_stage = None
        self._poses = []
        self._carry = None
        self._map_anew()

    def _map_anew(self) -> None:
        """A fresh mapper at scan 0, its checkpoints gone but the first."""
        self.mapper = self._make_mapper()
        self.position = 0
        self._forget_last()
        self.grid_replaced = True
        self._checkpoints.clear()
        self._checkpoint_bytes = 0
        self._save_checkpoint()

    def _save_checkpoint(self) -> None:
        state = _state_of(self.mapper)
        n = _state_nbytes(state)
        self._checkpoints[self.position] = (state, n)
        self._checkpoint_bytes += n
        while self._checkpoint_bytes > self.budget_bytes and len(self._checkpoints) > 2:
            self._thin()

    def _thin(self) -> None:
        """Drop every checkpoint not on the doubled interval (keeps 0)."""
        self.interval *= 2
        for pos in list(self._checkpoints):
            if pos != 0 and pos % self.interval:
                _, n = self._checkpoints.pop(pos)
                self._checkpoint_bytes -= n

    def _restore(self, pos: int) -> None:
        (kind, value), _ = self._checkpoints[pos]
        if kind == "state":
            mapper = self._make_mapper()
            mapper.set_state(value)  # copies the arrays in: the checkpoint stays intact
        else:
            mapper = copy.deepcopy(value)
        self.mapper = mapper
        self.position = pos
        self._forget_last()
        self.grid_replaced = True

    def set_poses(self, poses) -> None:
        """Map scans ``[0, len(poses))`` at ``poses`` ((N, 3) x_cm, y_cm, theta_rad) from now on.

        The map starts again from scan 0 (every checkpoint is stale); the
        caller seeks back to where it was.
        """
        arr = np.asarray(poses, dtype=float).reshape(-1, 3)
        n = min(len(arr), len(self._poses))
        if n == 0:
            return
        last_stage = self._stage_pose(n - 1)
        # in bulk, and each kept as [x, y, theta] until it is mapped (_pose_at): this
        # runs in one pump, for every scan of a long log
        rows = arr[:n].tolist()
        ok = np.isfinite(arr[:n]).all(axis=1).tolist()
        self._poses[:n] = [r if f else old for r, f, old in zip(rows, ok, self._poses[:n])]
        if last_stage is not None and ok[n - 1]:
            # the stage goes on in its own frame: later poses follow the last optimised one
            self._carry = _compose(tuple(rows[n - 1]), _inverse(last_stage))
        self._map_anew()

    def _stage_pose(self, i: int):
        st = self.pose_stage
        if st is None:
            return None
        tr = st.tracked_trajectory
        if i >= len(tr) or not np.all(np.isfinite(tr[i])):
            return None
        return tuple(float(v) for v in tr[i])

    def _posed(self, scan: Scan) -> Scan:
        """``scan`` at the pose it is mapped at (see the module docstring)."""
        if self.pose_stage is None and self._make_stage is not None:
            self.pose_stage = self._make_stage(scan.pose is not None)
        st = self.pose_stage
        if st is None or not st.active:
            return scan
        i = self.position
        if i < len(self._poses):
            return replace(scan, pose=self._pose_at(i))
        try:
            pose = st.correct(scan, self.mapper)[0].pose
        except Exception:
            # one scan the matcher cannot take must not stop the run: its odometry stands
            self.pose_failures += 1
            pose = scan.pose
        if pose is not None and self._carry is not None:
            pose = Pose(*_compose(self._carry, (pose.x_cm, pose.y_cm, pose.theta_rad)))
        self._poses.append(pose)
        return replace(scan, pose=pose)

    def _forget_last(self) -> None:
        self.last_odometry = None
        self.last_scan = None
        self.last_region = None
        self.last_corrected_cm = None
        self.last_beam_kind = None

    # -- mapping ---------------------------------------------------------
    def step(self):
        """Map the next scan of the source.

        Returns
        -------
        Region or None
            The grid region changed by this scan; None if the scan has no
            pose (nothing mapped) or the source has no next scan.
        """
        if self.position >= len(self.source):
            return None
        source_scan = self.source.scan(self.position)
        scan = self._posed(source_scan)
        region = None
        mapper = self.mapper
        before = getattr(mapper, "last_corrected_cm", None)
        try:
            if scan.pose is not None and scan.pose.is_finite():
                region = mapper.step(scan.pose, scan.ranges_cm, scan.t_s)
        except Exception:
            # the scan is passed over (counted), so one bad scan cannot stall a
            # replay; the caller hears of it
            self.position += 1
            self.failed_scans += 1
            self._forget_last()
            self.last_scan = scan
            self.last_odometry = source_scan.pose
            raise
        self.position += 1
        self.last_scan = scan
        self.last_odometry = source_scan.pose
        self.last_region = region
        # a mapper's step stores new arrays: the same object means it did not
        # map this scan (skipped, or no pose), so there is nothing of it to show
        corrected = getattr(mapper, "last_corrected_cm", None)
        fresh = corrected is not None and corrected is not before
        self.last_corrected_cm = corrected if fresh else None
        self.last_beam_kind = getattr(mapper, "last_beam_kind", None) if fresh else None
        if self.position % self.interval == 0 and self.position not in self._checkpoints:
            self._save_checkpoint()
        return region

    def seek_steps(self, target: int) -> Iterator[tuple[int, int]]:
        """Bring the map to ``target`` scans, one scan per iteration.

        Restores the nearest checkpoint at or before ``target`` when that is
        closer than mapping on from the current position.

        Yields
        ------
        (done, total) : tuple of int
            Scans mapped so far in this seek and scans it needs.
        """
        target = max(0, min(int(target), len(self.source)))
        if target < self.position or self._best_checkpoint(target) > self.position:
            self._restore(self._best_checkpoint(target))
        total = target - self.position
        done = 0
        while self.position < target:
            self.step()
            done += 1
            yield done, total

    def seek(self, target: int) -> None:
        """:meth:`seek_steps` run to the end."""
        for _ in self.seek_steps(target):
            pass

    def _best_checkpoint(self, target: int) -> int:
        return max(p for p in self._checkpoints if p <= target)
