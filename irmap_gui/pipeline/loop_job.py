"""Loop closure for the pipeline (``pose = slam``): optimised in a thread, re-mapped by the pump.

:class:`LoopClosing` is a part of :class:`~irmap_gui.pipeline.pipeline.Pipeline`
(as :class:`~irmap_gui.pipeline.live.LiveLink` is). The optimisation (loop
detection by scan-to-submap matching and the gtsam pose graph, seconds for a
long run) works on a snapshot of the stage's poses and scans in a thread of
its own, so neither the GUI thread nor :meth:`Pipeline.pump` ever waits for
it. The thread only makes the scans' end points; the search and the solver
run in a child process (:func:`run_close_loops`): gtsam's solver holds the
interpreter lock for the whole optimisation (a third of a second and more),
which in a thread would freeze the GUI as long. The pump picks up the result, re-maps from the log with the optimised
poses (:meth:`~irmap_gui.pipeline.checkpoints.CheckpointedMapper.set_poses`)
and says what was found in ``message_logged`` events (the Messages dock).
"""

from __future__ import annotations

import threading

import numpy as np

#: Live scans between loop-closure optimisations.
SLAM_LIVE_EVERY = 600


def _close_loops_job(poses, points, cell_cm, odometry=None):
    from irmap_gui.core.pose.loop_closure import close_loops

    optimised, closures = close_loops(poses, points, cell_cm=cell_cm, odometry=odometry)
    return np.asarray(optimised, dtype=float).reshape(-1, 3), list(closures)


def run_close_loops(poses, points, cell_cm: float, odometry=None):
    """Loop closure and the pose graph (``close_loops``) in a child process; (optimised, closures).

    The child is started for the job (``spawn``: no copy of the parent's
    threads and locks) and given only arrays; its own interpreter lock is
    the one gtsam holds.
    """
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(_close_loops_job, (np.asarray(poses, dtype=float), list(points), float(cell_cm),
                                             odometry))


class LoopClosing:
    """The loop-closure half of the pipeline (its state: :meth:`_init_loop_closing`)."""

    def _init_loop_closing(self) -> None:
        """One optimisation at a time, in its own thread; called by ``Pipeline.__init__``."""
        self._opt_lock = threading.Lock()
        self._opt_thread: threading.Thread | None = None
        self._opt_result = None      # (stage, n, poses, closures) or (stage, exc)
        self._opt_done_n = 0         # scans covered by the last optimisation started

    @property
    def optimising(self) -> bool:
        """A loop-closure optimisation is running, or its result waits for the pump."""
        t = self._opt_thread
        return (t is not None and t.is_alive()) or self._opt_result is not None

    def optimise_poses(self) -> bool:
        """Start a loop-closure optimisation of the poses so far, in a thread; False if none started.

        Only with ``pose = slam``, one at a time. The pump takes the result
        (:meth:`_take_optimised`): it re-maps from the log with the optimised
        poses and sends a ``message_logged`` event.
        """
        stage = self._cm.pose_stage
        if stage is None or stage.resolved_pose != "slam" or self.optimising:
            return False
        # a snapshot: the stage goes on correcting scans while the thread works
        snap = stage.loop_snapshot(self._cm.frontier)
        if snap is None or len(snap[1]) < 2:
            return False
        poses, ranges, points_of = snap
        n = len(ranges)
        odometry = stage.loop_odometry(n)
        cell_cm = float(self._settings.cell_cm)
        self._opt_done_n = n

        def work():
            try:
                points = [points_of(r) for r in ranges]
                optimised, closures = run_close_loops(poses, points, cell_cm, odometry)
                result = (stage, n, np.asarray(optimised, dtype=float).reshape(-1, 3), list(closures))
            except Exception as exc:  # said in the messages, by the pump
                result = (stage, exc)
            with self._opt_lock:
                self._opt_result = result

        self._opt_thread = threading.Thread(target=work, name="irmap-loop-closure", daemon=True)
        self._opt_thread.start()
        self._emit("message_logged", "info", f"loop closure: optimising the poses of {n} scans")
        return True

    def _maybe_optimise(self) -> None:
        stage = self._cm.pose_stage
        if stage is None or stage.resolved_pose != "slam" or self.optimising:
            return
        n = self._cm.frontier
        if self._mode == "replay" and self._cm.position == len(self._source) and n > self._opt_done_n \
                and n == len(self._source):
            self.optimise_poses()
        elif self._mode == "live" and n - self._opt_done_n >= SLAM_LIVE_EVERY:
            self.optimise_poses()

    def _take_optimised(self) -> None:
        """Hand the optimised poses to the mapper; the re-map is a job of the pump's.

        The map starts again from scan 0 and the pump maps towards where it
        was slice by slice, under each pump's deadline, as any re-map
        (``Pipeline._advance``): never the whole log in one pump.
        """
        with self._opt_lock:
            result, self._opt_result = self._opt_result, None
        if result is None:
            return
        stage = result[0]
        if stage is not self._cm.pose_stage:
            return  # the run was restarted meanwhile (new settings, a new log)
        if len(result) == 2:
            self._emit("error_occurred", f"loop closure failed: {type(result[1]).__name__}: {result[1]}")
            return
        _, n, poses, closures = result
        stage.closures = closures
        stage.stats.loop_closures = len(closures)
        target = max(self._target, self._cm.position)
        self._cm.set_poses(poses)
        for c in closures[:20]:
            self._emit("message_logged", "info", f"loop closure: {_closure_text(c)}")
        self._emit("message_logged", "info",
                   f"loop closure: {len(closures)} closure(s) found over {n} scans; "
                   f"re-mapping with the optimised poses")
        self._start_remap(target)


def _closure_text(c) -> str:
    """One loop closure, for the messages."""
    i, j = getattr(c, "i", None), getattr(c, "j", None)
    score = getattr(c, "score", None)
    text = f"scan {j} matches scan {i}" if i is not None and j is not None else str(c)
    if isinstance(score, float):
        text += f" (score {score:.2f})"
    return text
