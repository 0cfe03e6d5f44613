"""The pipeline: scans from a source, mapped with checkpoints, recorded, handed out as patches and events.

:class:`Pipeline` owns the source (a live link, the virtual robot on its
pseudo-terminal, or a recorded log), the recorder, the scan assembler, the
:class:`~irmap_gui.pipeline.checkpoints.CheckpointedMapper` and the replay
clock. It is driven by plain method calls from one thread (``open_log``,
``seek``, ``apply_settings``, ...) and by :meth:`Pipeline.pump`, which does at
most one slice of work (mapping towards the target, reconnecting) and returns
how long its caller may rest. The GUI's worker (``ui/worker.py``) calls it
from a timer in its thread and turns its events into Qt signals; tests call
it directly.

Outputs:

- events, ``(name, *args)`` (the names are the worker's signal names:
  ``log_opened``, ``replay_position_changed``, ``error_occurred``, ...),
  passed to ``on_event`` or, without one, queued for :meth:`take_events`;
- map patches in a one-slot mailbox, :meth:`take_patch`, safe from any thread
  (see :mod:`irmap_gui.pipeline.patches`).

Poses: every scan, live or replayed, goes through the pose stage
(:mod:`irmap_gui.pipeline.pose_stage`, the settings' ``pose``) before the
mapper; see :mod:`irmap_gui.pipeline.checkpoints` for why seeks stay exact.
With ``slam``, loop closure (:mod:`irmap_gui.pipeline.loop_job`) optimises in
a thread of its own and hands the poses back for a re-map, pump by pump.
Sessions: :mod:`irmap_gui.pipeline.session_io`.
"""

from __future__ import annotations

import collections
import sys
import threading
import time
from pathlib import Path

import numpy as np

from irmap_gui.core.spec import SensorSpec
from irmap_gui.pipeline import stats as st
from irmap_gui.pipeline.checkpoints import CheckpointedMapper
from irmap_gui.pipeline.display_gate import DisplayGate
from irmap_gui.pipeline.live import LiveLink
from irmap_gui.core.region import union_box
from irmap_gui.pipeline.loop_job import LoopClosing
from irmap_gui.pipeline.patches import MapPatch, local_map, region_tuple
from irmap_gui.pipeline.session_io import SessionFiles
from irmap_gui.pipeline.sources import ScanList, log_settings, open_log_source
from irmap_gui.store.recorder import default_recordings_dir
from irmap_gui.store.replay import check_speed, replay_clock

#: Speeds offered for replay; None is "as fast as possible".
REPLAY_SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, None)

#: Rest (ms) the pump asks for when there is nothing to do.
IDLE_REST_MS = 10

#: Least time (s) between whole-map patches while a re-map or seek job runs:
#: a map mapped again from scan 0 grows many times a second, and each growth
#: would be a whole-map redraw for the GUI.
JOB_FULL_PATCH_S = 0.1



class Pipeline(LiveLink, LoopClosing, SessionFiles):
    """Acquisition and mapping, driven by method calls from one thread.

    Parameters
    ----------
    settings : MapperSettings or None
        Initial mapper settings (the defaults when None).
    corrector : Corrector or None
        The range corrector (the paper's network when None).
    spec : SensorSpec
        Required (keyword): the profile of the app's scanner, used for sources
        that name none (a log or a port without a profile of its own).
    recordings_dir : Path or None
        Where recordings go (:func:`~irmap_gui.store.recorder.default_recordings_dir`
        when None, found when first needed).
    start_virtual : callable (world, seed, speed) -> handle, or None
        Starts a virtual robot on a pseudo-terminal; the handle has ``.path``
        and ``.stop()``. Defaults to :func:`irmap_gui.device.virtual_port.start_pty`.
    virtual_speed : float
        Time factor of the virtual robots (1.0 = real time).
    port_lister : callable () -> list, or None
        Lists serial ports (defaults to :func:`irmap_gui.device.link.list_ports`).
    link_factory : callable (port, **kw) -> link, or None
        Opens a serial link (defaults to :class:`irmap_gui.device.link.SerialLink`).
    checkpoint_interval : int
        Scans between replay checkpoints.
    publish_hz : float
        Upper rate of map patches and position events.
    slice_s : float
        Longest uninterrupted piece of work of one :meth:`pump`.
    rest_ms : int
        Rest :meth:`pump` asks for between slices of a long job, so that the
        GUI thread gets the interpreter lock without waiting.
    reconnect_interval_s : float
    on_event : callable (name, *args) or None
        Receives every event; without it they are queued (:meth:`take_events`).
    clock : callable () -> float
        Monotonic seconds: the replay's pace and every rate limit.

    Attributes
    ----------
    stop_event : threading.Event
        Set (from any thread) to stop a long job at the next scan.
    identity : dict or None
        What the device said it is (``$ID``).
    """

    def __init__(self, settings=None, corrector=None, *, spec: SensorSpec,
                 recordings_dir: Path | None = None, start_virtual=None,
                 virtual_speed: float = 1.0, port_lister=None, link_factory=None,
                 checkpoint_interval: int = 200, publish_hz: float = 60.0,
                 slice_s: float = 0.016, rest_ms: int = 4, reconnect_interval_s: float = 0.5,
                 on_event=None, clock=time.monotonic):
        from irmap_gui.core.corrector import PAPER_CORRECTOR
        from irmap_gui.core.mapper import MapperSettings

        self._settings = settings if settings is not None else MapperSettings()
        self._corrector = corrector if corrector is not None else PAPER_CORRECTOR
        self._spec = spec
        # the default folder is found only when needed: it may ask Qt where the
        # application's data go, which a pipeline without a GUI should not load
        self._recordings_folder = Path(recordings_dir) if recordings_dir else None
        self._start_virtual = start_virtual
        self._virtual_speed = float(virtual_speed)
        self._port_lister = port_lister
        self._link_factory = link_factory
        self._checkpoint_interval = int(checkpoint_interval)
        self._publish_period = 1.0 / float(publish_hz)
        self.slice_s = float(slice_s)
        self._rest_ms = int(rest_ms)
        self._reconnect_interval_s = float(reconnect_interval_s)
        self._event_sink = on_event
        self._events: collections.deque = collections.deque()
        self._now = clock
        #: closed by the GUI while it draws a frame; mapping waits at it between scans
        self.display_gate = DisplayGate()

        self.stop_event = threading.Event()
        self._closed = False
        self._last_failure: dict = {}
        self._inbox: collections.deque = collections.deque()

        # link (see LiveLink)
        self._link = None
        self._virtual = None
        self._port_spec: dict | None = None
        self._link_up = False
        self._auto_reconnect = True
        self._record_on_connect = True
        self._next_reconnect = None
        self._assembler = None
        self._list_error = None
        self.identity: dict | None = None
        self._recorder = None
        self._last_recording: Path | None = None

        # mapping
        self._mode = "idle"          # idle | live | replay
        self._source = ScanList()
        self._cm = CheckpointedMapper(self._make_mapper, self._source,
                                      interval=self._checkpoint_interval, make_stage=self._make_stage)
        self._target = 0
        self._seek_gen = None
        self._seek_target = None
        self._job = None             # (kind, total) of the running long job
        self._traj = np.full((0, 4), np.nan)  # t_s, x_cm, y_cm, theta_rad per scan
        self._odo_traj = np.full((0, 4), np.nan)  # t_s, x_cm, y_cm, theta_rad of the source's pose per scan

        self._init_loop_closing()  # slam (see LoopClosing)
        self._stored_map = False     # a session's map as saved, no log behind it (SessionFiles)

        # replay
        self._playing = False
        self._speed: float | None = 1.0
        self._loop = False
        self._play_times = np.zeros(0)
        self._anchor = (0.0, 0)      # (clock time, scan index) when play started

        # publishing
        self._mail_lock = threading.Lock()
        self._mailbox: MapPatch | None = None
        self._last_take = 0.0
        self._last_position_signal = 0.0
        self._position_sent = None
        self._last_job_signal = 0.0
        self._dirty = None
        self._dirty_full = True
        self._meta_dirty = True
        self._version = 0
        self._last_publish = 0.0
        self._grid_sig = None

        # statistics
        self._frames = 0
        self._rx_bytes = 0
        self._steps = 0
        self._arrivals: collections.deque = collections.deque(maxlen=64)
        self._last_stats = self._now()
        self._stats_window = (self._now(), 0, 0, 0)

    # -- state, for callers and tests -------------------------------------
    @property
    def settings(self):
        return self._settings

    @property
    def corrector(self):
        return self._corrector

    @property
    def spec(self) -> SensorSpec:
        return self._spec

    @property
    def mapper(self):
        """The mapper whose grid holds the first :attr:`position` scans."""
        return self._cm.mapper

    @property
    def mode(self) -> str:
        """``"idle"``, ``"live"`` or ``"replay"``."""
        return self._mode

    @property
    def position(self) -> int:
        """Scans mapped (the map holds scans ``[0, position)``)."""
        return self._cm.position

    @property
    def n_scans(self) -> int:
        """Scans of the source so far."""
        return len(self._source)

    @property
    def target(self) -> int:
        """Where the map is heading (the position once the pipeline is idle)."""
        return self._target

    @property
    def playing(self) -> bool:
        return self._playing

    @property
    def idle(self) -> bool:
        """Nothing left to map: the map is at its target and no job runs."""
        return self._cm.position == self._target and self._seek_gen is None and not (
            self._playing and self._mode == "replay")

    @property
    def checkpoint_positions(self) -> list[int]:
        return self._cm.checkpoint_positions

    @property
    def checkpoint_interval(self) -> int:
        return self._cm.interval

    @property
    def checkpoint_bytes(self) -> int:
        return self._cm.checkpoint_bytes

    @property
    def _recordings_dir(self) -> Path:
        if self._recordings_folder is None:
            self._recordings_folder = default_recordings_dir()
        return self._recordings_folder

    @property
    def recording_path(self) -> Path | None:
        return self._recorder.path if self._recorder is not None else None

    def trajectory(self) -> np.ndarray:
        """(N, 4) t_s, x_cm, y_cm, theta_rad of the mapped scans that had a pose (the corrected poses)."""
        t = self._traj[: min(self._cm.position, len(self._traj))]
        return t[np.isfinite(t[:, 1])].copy()

    def odometry_trajectory(self) -> np.ndarray:
        """(N, 4) t_s, x_cm, y_cm, theta_rad of the mapped scans' odometry poses (as the source gave them)."""
        t = self._odo_traj[: min(self._cm.position, len(self._odo_traj))]
        return t[np.isfinite(t[:, 1])].copy()

    @property
    def pose_stage(self):
        """The pose stage of the current run (None before its first scan)."""
        return self._cm.pose_stage


    # -- events -------------------------------------------------------------
    def _emit(self, name: str, *args) -> None:
        if self._event_sink is not None:
            self._event_sink(name, *args)
        else:
            self._events.append((name, *args))

    def take_events(self) -> list[tuple]:
        """The queued events ``(name, *args)``, oldest first (without ``on_event``)."""
        out = list(self._events)
        self._events.clear()
        return out

    # -- lifecycle ----------------------------------------------------------
    def close(self) -> None:
        """End everything: the link, the virtual robot, the recording, the log."""
        if self._closed:
            return
        self._closed = True
        self.stop_event.set()
        self._close_link("application closed", user=True)
        self._stop_recording()
        self._source.close()

    def _make_mapper(self):
        from irmap_gui.core.corrector import PAPER_CORRECTOR
        from irmap_gui.core.mapper import Mapper

        # the paper's network only for a scanner whose profile names it; a calibration's always
        paper_only = self._corrector is PAPER_CORRECTOR and self._spec.corrector != "paper"
        return Mapper(self._settings, corrector=None if paper_only else self._corrector, spec=self._spec)

    def _make_stage(self, has_odometry: bool):
        from irmap_gui.pipeline.pose_stage import PoseStage

        return PoseStage(self._settings, self._spec, has_odometry=has_odometry)

    def _new_source(self, source) -> None:
        """Map ``source`` from scan 0 (a new growing list for a live session when None)."""
        self._source.close()
        self._source = ScanList() if source is None else source
        self._traj = np.full((0, 4), np.nan)
        self._odo_traj = np.full((0, 4), np.nan)
        self._cm = CheckpointedMapper(self._make_mapper, self._source, interval=self._checkpoint_interval,
                                      make_stage=self._make_stage)
        self._opt_done_n = 0
        self._seek_gen = None
        self._target = 0
        self._dirty_full = True
        self._stored_map = False

    # -- the pump -------------------------------------------------------------
    def pump(self, deadline: float | None = None) -> int:
        """Do one slice of work, until ``deadline`` (clock seconds; ``slice_s`` from now when None).

        Returns
        -------
        int
            Milliseconds the caller may rest before the next pump.
        """
        t0 = self._now()
        deadline = t0 + self.slice_s if deadline is None else deadline
        try:
            return self._pump_once(t0, deadline)
        except Exception as exc:  # a bug or a bad scan must not kill the pipeline or loop hot
            self._seek_gen = None
            self._report_failure(exc)
            return IDLE_REST_MS

    def _pump_once(self, t0: float, deadline: float) -> int:
        self._drain_inbox()
        self._take_optimised()
        if self._next_reconnect is not None and t0 >= self._next_reconnect:
            self._try_reconnect()
        try:
            busy = self._advance(deadline)
        except Exception as exc:
            busy = False
            self._seek_gen = None
            self._report_failure(exc)
        now = self._now()
        if busy or now - self._last_publish >= self._publish_period:
            self._publish()  # before resting: the GUI finds the newest map whenever it looks
        if not busy:
            self._maybe_optimise()
        if not busy and self._position_sent != (self._mode, self._cm.position):
            self._publish(force=True)  # at rest: the last map and position, whatever the rate
        if now - self._last_stats >= 0.5:
            self._emit_stats(now)
        if not busy:
            return IDLE_REST_MS
        # busy: come back almost at once, but leave the interpreter to the GUI
        # thread for a moment between slices (the GIL is shared); and longer
        # while the GUI is late taking patches, so that "as fast as possible"
        # still leaves it time to draw (but a GUI that takes nothing at all
        # does not hold mapping back)
        if 0.045 < now - self._last_take < 0.25:
            return max(self._rest_ms, 12)  # the GUI's ~45 Hz take is late: it is starved
        return self._rest_ms

    def _report_failure(self, exc: BaseException) -> None:
        """Say once (per message, per 5 s) that mapping failed; stop playing."""
        text = f"mapping failed at scan {self._cm.position}: {type(exc).__name__}: {exc}"
        key = f"{type(exc).__name__}: {exc}"
        now = self._now()
        if self._last_failure.get(key, -1e9) + 5.0 <= now:
            self._last_failure[key] = now
            import traceback

            traceback.print_exception(exc, file=sys.stderr)
            self._emit("error_occurred", text)
        if self._mode == "replay":
            self._target = self._cm.position  # stay here; live mode goes on with the next scan
            if self._playing:
                self._playing = False
                self._emit("playing_changed", False)
        if self._job is not None:
            self._emit("job_progress", self._job[0], self._job[1], 0)
        self._job = None

    def _advance(self, deadline: float) -> bool:
        """Move the map towards the target; True while more work is waiting."""
        if self._mode == "replay" and self._playing:
            self._target = self._play_target()
        target = self._target
        if self._cm.position == target and self._seek_gen is None:
            if self._mode == "replay" and self._playing and target >= len(self._source):
                self._replay_end()
            return False
        if self._seek_gen is None or self._seek_target != target:
            self._seek_gen = self._cm.seek_steps(target)
            self._seek_target = target
        finished = True
        for _ in self._seek_gen:
            self._after_step()
            self.display_gate.wait()
            now = self._now()
            if now - self._last_publish >= self._publish_period:
                self._publish()  # mid-slice: a patch is ready whenever the GUI looks
            if now >= deadline or self.stop_event.is_set():
                finished = False
                break
        if self._cm.grid_replaced:
            self._after_step()
        if finished:
            self._seek_gen = None
            if not self._playing:
                self._publish(force=True)  # the map and the position where it stopped
        if self._job is not None:
            kind, jtotal = self._job
            if finished:
                self._job = None
                self._emit("job_progress", kind, jtotal, 0)
            elif self._now() - self._last_job_signal >= 0.1:
                self._last_job_signal = self._now()
                self._emit("job_progress", kind, self._cm.position, jtotal)
        return not finished or (self._mode == "replay" and self._playing and self._speed is None)

    def _after_step(self) -> None:
        cm = self._cm
        self._steps += 1
        if cm.grid_replaced:
            cm.grid_replaced = False
            self._dirty_full = True
        region = cm.last_region
        if region is not None:
            r = region_tuple(region)
            if r[1] > r[0] and r[3] > r[2]:
                self._dirty = union_box(self._dirty, r)
        scan = cm.last_scan
        if scan is not None and scan.pose is not None:
            i = cm.position - 1
            if i >= len(self._traj):
                grown = np.full((max(2 * len(self._traj), i + 1, 256), 4), np.nan)
                grown[: len(self._traj)] = self._traj
                self._traj = grown
            self._traj[i] = (scan.t_s, scan.pose.x_cm, scan.pose.y_cm, scan.pose.theta_rad)
        odo = cm.last_odometry
        if odo is not None and scan is not None:
            i = cm.position - 1
            if i >= len(self._odo_traj):
                grown = np.full((max(2 * len(self._odo_traj), i + 1, 256), 4), np.nan)
                grown[: len(self._odo_traj)] = self._odo_traj
                self._odo_traj = grown
            self._odo_traj[i] = (scan.t_s, odo.x_cm, odo.y_cm, odo.theta_rad)
        g = cm.mapper.grid
        sig = (g.log_odds.shape, float(g.x0_cm), float(g.y0_cm), float(g.cell_cm))
        if sig != self._grid_sig:
            self._grid_sig = sig
            self._dirty_full = True
        self._meta_dirty = True

    # -- publishing ---------------------------------------------------------
    def take_patch(self) -> MapPatch | None:
        """The newest map patch, or None; safe from any thread.

        The patch covers every change since the previous call.
        """
        with self._mail_lock:
            p, self._mailbox = self._mailbox, None
        self._last_take = self._now()
        return p

    def publish_now(self) -> None:
        """Put a patch of the map as it is now in the mailbox, whatever the rate limit."""
        self._publish(force=True)

    def _publish(self, force: bool = False) -> None:
        if not (self._meta_dirty or self._dirty is not None or self._dirty_full) and not force:
            return
        if not force and self._job is not None and self._dirty_full \
                and self._now() - self._last_publish < JOB_FULL_PATCH_S:
            return  # the job's next whole map comes soon enough (and its last one is forced)
        with self._mail_lock:
            prev, self._mailbox = self._mailbox, None
        g = self._cm.mapper.grid
        H, W = g.log_odds.shape
        full = self._dirty_full or (prev is not None and prev.grid_changed)
        region = None if full else union_box(prev.region if prev is not None else None, self._dirty)
        if full:
            region = (0, H, 0, W)
            lo = g.log_odds.copy()
            counts = np.asarray(g.counts, dtype=np.uint32).copy()
        elif region is None:
            region = (0, 0, 0, 0)
            lo = np.zeros((0, 0))
            counts = np.zeros((0, 0), dtype=np.uint32)
        else:
            r0, r1, c0, c1 = region
            lo = g.log_odds[r0:r1, c0:c1].copy()
            counts = np.asarray(g.counts[r0:r1, c0:c1], dtype=np.uint32).copy()
        self._version += 1
        scan = self._cm.last_scan
        pose = scan.pose if scan is not None else None
        raw = corrected = points = None
        if scan is not None:
            raw = np.asarray(scan.ranges_cm, dtype=float)
            corrected, points = self._scan_view(raw, pose)
        n = min(self._cm.position, len(self._traj))
        traj = self._traj[:n, 1:3]
        traj = traj[np.isfinite(traj[:, 0])] if n else np.zeros((0, 2))
        stage = self._cm.pose_stage
        odo = self.odometry_trajectory()[:, 1:3] if stage is not None and stage.active else None
        local_region, local = local_map(self._cm.mapper)
        patch = MapPatch(
            version=self._version, scan_index=self._cm.position, region=region,
            log_odds=lo, counts=counts, grid_shape=(H, W), cell_cm=float(g.cell_cm),
            x0_cm=float(g.x0_cm), y0_cm=float(g.y0_cm), grid_changed=full, pose=pose,
            trajectory=traj.copy(), scan_points=points, raw_ranges_cm=raw,
            corrected_ranges_cm=corrected, local_region=local_region, local_log_odds=local,
            odometry_trajectory=odo,
        )
        with self._mail_lock:
            self._mailbox = patch
        self._dirty = None
        self._dirty_full = False
        self._meta_dirty = False
        self._last_publish = self._now()
        # position events at most ~15 a second: each is an event for the GUI
        if self._last_publish - self._last_position_signal >= 0.066 or force:
            self._signal_position()

    def _signal_position(self) -> None:
        self._last_position_signal = self._now()
        self._position_sent = (self._mode, self._cm.position)
        self._emit("scan_mapped", self._cm.position)
        if self._mode == "replay":
            self._emit("replay_position_changed", self._cm.position, self._time_of(self._cm.position))

    def _scan_view(self, raw_cm: np.ndarray, pose):
        """The last scan's corrected readings and world points, as the mapper mapped them."""
        from irmap_gui.core.mapper import kernels  # no numba import while the plain kernels map

        cm = self._cm
        mapper = cm.mapper
        corrected, kind = cm.last_corrected_cm, cm.last_beam_kind
        if corrected is None:
            # not mapped (no pose, or its mapping failed): classed by the same rules
            try:
                with np.errstate(all="ignore"):
                    corrected, kind = mapper.classify(raw_cm)
            except Exception:  # reported by the mapping step that uses the same corrector
                return np.full(raw_cm.shape, np.nan), None
        corrected = np.array(corrected, dtype=float)
        if pose is None or kind is None:
            return corrected, None
        ok = kind == kernels.BEAM_RETURN
        sx, sy, heading = mapper.sensor_pose(pose)
        angles = self._spec.beam_angles_rad[ok] + heading + mapper.mount.theta_rad
        r = corrected[ok]
        return corrected, np.column_stack([sx + r * np.cos(angles), sy + r * np.sin(angles)])

    # -- statistics -----------------------------------------------------------
    def _emit_stats(self, now: float) -> None:
        t_prev, frames_prev, steps_prev, bytes_prev = self._stats_window
        dt = max(now - t_prev, 1e-6)
        stats = {
            "mode": self._mode,
            "link_up": self._link_up,
            "frames_per_s": (self._frames - frames_prev) / dt,
            "bytes_per_s": (self._rx_bytes - bytes_prev) / dt,
            "mapper_scans_per_s": (self._steps - steps_prev) / dt,
            "scans": len(self._source),
            "position": self._cm.position,
            "recording": str(self._recorder.path) if self._recorder else "",
            "recorded_lines": self._recorder.lines if self._recorder else 0,
            "checkpoints": len(self._cm.checkpoint_positions),
            "checkpoint_mb": self._cm.checkpoint_bytes / 2**20,
        }
        stage = self._cm.pose_stage
        if stage is not None:
            stats["pose"] = stage.stats.as_dict()
            stats["pose"]["optimising"] = self.optimising
        stats.update(st.decoder_stats(getattr(self._link, "decoder", None)))
        stats.update(st.assembler_stats(self._assembler))
        stats.update(st.period_stats(self._arrivals, self._spec.scan_period_s))
        self._stats_window = (now, self._frames, self._steps, self._rx_bytes)
        self._last_stats = now
        self._emit("stats_updated", stats)

    # -- replay ---------------------------------------------------------------
    def _end_live(self) -> None:
        """The live session is over: its scans stay browsable like a replay."""
        if self._mode == "live" and len(self._source) == 0:
            self._mode = "idle"
        elif self._mode == "live":
            self._mode = "replay"
            self._playing = False
            self._play_times = replay_clock(self._source.host_times)
            self._emit("log_opened", {"path": "", "n_scans": len(self._source),
                                      "duration_s": self._duration(), "problems": [], "live": True})
            self._emit("replay_position_changed", self._cm.position, self._time_of(self._cm.position))

    def _duration(self) -> float:
        return float(self._play_times[-1]) if len(self._play_times) else 0.0

    def open_log(self, path, *, sensor_defaults: bool = True) -> None:
        """Replay a recorded ``.irlog`` (it ends a live link).

        ``sensor_defaults``: a log that names its own scanner maps to that
        scanner's R_max unless R_max was set to another (a session's own
        settings are kept: it opens its log without).
        """
        path = Path(path)
        self._close_link("opened a log", user=True)
        self._stop_recording()
        try:
            # the app's own sensor for logs that name none, even after one that did
            if not getattr(self, "_spec_from_log", False):
                self._app_spec = self._spec
            source = open_log_source(path, self._app_spec)
        except Exception as exc:
            self._emit("error_occurred", f"could not open {path}: {exc}")
            return
        file_spec = getattr(source, "spec", None)  # the scanner the log describes
        self._spec_from_log = file_spec is not None and file_spec is not self._app_spec
        self._spec = file_spec or self._app_spec
        if sensor_defaults:
            self._settings, self._log_r_max = log_settings(self._settings, self._app_spec, self._spec,
                                                           self._spec_from_log,
                                                           getattr(self, "_log_r_max", None))
        problems = [str(p) for p in (getattr(source, "problems", None) or [])]
        for p in problems[:20]:
            self._emit("message_logged", "warning", p)
        if len(source) == 0:
            self._emit("error_occurred", f"{path}: the log holds no scans")
        self._new_source(source)
        self._mode = "replay"
        self._playing = False
        self._play_times = replay_clock(source.host_times)
        # the settings and scanner it maps with, for the settings dock to show
        self._emit("log_opened", {"path": str(path), "n_scans": len(source),
                                  "duration_s": self._duration(), "problems": problems, "live": False,
                                  "settings": self._settings, "sensor": self._spec})
        self._emit("replay_position_changed", 0, 0.0)
        self._emit("playing_changed", False)

    def _leave_replay(self) -> None:
        if self._playing:
            self._playing = False
            self._emit("playing_changed", False)

    def _time_of(self, position: int) -> float:
        if len(self._play_times) == 0:
            return 0.0
        return float(self._play_times[min(max(position - 1, 0), len(self._play_times) - 1)])

    def _anchor_at(self, index: int) -> None:
        self._anchor = (self._now(), min(index, max(len(self._play_times) - 1, 0)))

    def _play_target(self) -> int:
        n = len(self._source)
        if self._speed is None:
            return n
        wall0, i0 = self._anchor
        clock = self._play_times
        t_play = clock[min(i0, len(clock) - 1)] + (self._now() - wall0) * self._speed \
            if len(clock) else 0.0
        # scans whose replay time has come (scan i is due at clock[i])
        return max(int(np.searchsorted(clock, t_play, side="right")), self._cm.position
                   if self._seek_gen is None else self._target)

    def _replay_end(self) -> None:
        if self._loop and len(self._source) > 0:
            self._target = 0
            self._anchor = (self._now(), 0)
            self._seek_gen = None
            # restart: the first scan is due now
            self._cm.seek(0)
            self._after_step()
            return
        self._playing = False
        self._emit("playing_changed", False)
        self._publish(force=True)
        self._emit("replay_finished")

    def play(self, on: bool) -> None:
        if self._mode != "replay":
            self._emit("playing_changed", False)
            return
        if on and self._cm.position >= len(self._source):
            self._target = 0  # play again from the start
        self._playing = bool(on)
        self._anchor_at(self._target)
        self._emit("playing_changed", self._playing)

    def step(self, delta: int) -> None:
        if self._mode != "replay":
            return
        self._leave_replay()
        self._target = max(0, min(self._target + int(delta), len(self._source)))

    def seek(self, index: int) -> None:
        if self._mode != "replay":
            return
        self._target = max(0, min(int(index), len(self._source)))
        self._anchor_at(self._target)
        if abs(self._target - self._cm.position) > self._checkpoint_interval:
            self._job = ("seek", self._target)

    def set_speed(self, speed) -> None:
        """Replay speed: a factor of the recorded pace (0.25 to 16), or None for as fast as possible."""
        try:
            self._speed = check_speed(speed)
        except (TypeError, ValueError) as exc:
            self._emit("error_occurred", str(exc))
            return
        self._anchor_at(self._cm.position)

    def set_loop(self, on: bool) -> None:
        self._loop = bool(on)

    # -- settings -------------------------------------------------------------
    def apply_settings(self, settings, corrector=None, spec=None) -> None:
        """New mapper settings (and corrector, spec): re-map everything loaded up to where we were."""
        try:
            settings.validate()
        except (ValueError, TypeError) as exc:
            self._emit("error_occurred", f"mapper settings rejected: {exc}")
            return
        self._settings = settings
        if self.stored_map_only:  # nothing to map again: the map stays as the session saved it
            self._emit("message_logged", "warning", "the map is kept as the session saved it: "
                                                    "its log cannot make it again with new settings")
            return
        if corrector is not None:
            self._corrector = corrector
        if spec is not None:
            if getattr(self, "_spec_from_log", False):
                self._app_spec = spec  # for the next log that names none; this one keeps its own
            else:
                self._spec = spec
        target = max(self._target, self._cm.position)
        self._opt_done_n = 0
        try:
            self._cm.reset(self._make_mapper, self._make_stage)
        except Exception as exc:
            self._emit("error_occurred", f"mapper settings rejected: {exc}")
            return
        self._start_remap(target)

    def _start_remap(self, target: int) -> None:
        """The map was reset: map again up to ``target``, slice by slice (a ``remap`` job)."""
        self._seek_gen = None
        self._target = target
        self._dirty_full = True
        self._grid_sig = None
        if target > 0:
            self._job = ("remap", target)
            self._emit("job_progress", "remap", 0, target)
