"""The mapping worker: serial I/O, recording, decoding and mapping off the GUI thread.

:class:`MappingWorker` is a ``QObject`` moved to a ``QThread``. It owns the
serial link (or the virtual robot behind a pseudo-terminal), the recorder,
the frame decoder, the scan assembler, the mapper with its checkpoints and
the replay. The GUI talks to it only through queued signals
(:class:`WorkerCommands`) and hears back through past-tense signals; map
updates travel through a one-slot mailbox of :class:`MapPatch` objects that
the GUI's ~30 Hz timer takes (:meth:`MappingWorker.take_patch`).

Why patches and not whole grids: a 2001 x 2001 log-odds grid is 32 MB; copying
it for every frame would eat the 30 frames/s goal. The worker copies only the
region changed since the GUI last took the mailbox, and the GUI applies it to
its own mirror (:class:`MapMirror`), from which the views' snapshots are made.

Threads: the link's reader thread calls :meth:`MappingWorker._on_bytes`, which
writes the bytes to the log at once (so they are on disk as they arrive) and
queues them; everything else happens in the worker's thread, in slices of at
most ``slice_s`` seconds run by a timer, so commands are handled promptly.
The worker stops on a ``threading.Event``.
"""

from __future__ import annotations

import collections
import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import shiboken6
from PySide6.QtCore import QCoreApplication, QObject, QThread, QTimer, Signal, Slot

from irmap_gui.atomic import atomic_write_bytes
from irmap_gui.core.replay_mapper import CheckpointedMapper, ScanList
from irmap_gui.core.scan import Pose, Scan
from irmap_gui.core.snapshot import MapSnapshot
from irmap_gui.core.spec import PB9_01, SensorSpec

#: The bundled virtual robots: world name -> label shown to the user.
VIRTUAL_ROBOTS = {
    "lecture_room": "Virtual PB9-01 — lecture room",
    "calibration_rig": "Virtual PB9-01 — calibration rig",
}

#: Speeds offered for replay; None is "as fast as possible".
REPLAY_SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, None)

_MARKER_SUFFIX = ".recording"


# --------------------------------------------------------------------------
# map transport: worker -> GUI
# --------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MapPatch:
    """What changed in the map since the GUI last took the mailbox.

    Attributes
    ----------
    version : int
        Increases with every patch of a worker.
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


def _union(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))


def _readonly_view(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.setflags(write=False)
    return v


class MapMirror:
    """The GUI-side copy of the worker's grid, kept current by patches.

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
            local_log_odds=patch.local_log_odds,
        )
        return self.snapshot

    def frozen(self) -> MapSnapshot | None:
        """An independent copy of the newest snapshot, safe to keep."""
        s = self.snapshot
        if s is None:
            return None
        return replace(s, log_odds=self.log_odds.copy(), counts=self.counts.copy())


# --------------------------------------------------------------------------
# recording and crash recovery
# --------------------------------------------------------------------------
def default_recordings_dir() -> Path:
    """Where recordings go unless the user chose a folder.

    ``IRMAP_RECORDINGS_DIR`` overrides it; with ``IRMAP_NO_USER_SETTINGS``
    (tests) a temporary folder; otherwise the application data folder's
    ``recordings``.
    """
    env = os.environ.get("IRMAP_RECORDINGS_DIR")
    if env:
        return Path(env)
    if os.environ.get("IRMAP_NO_USER_SETTINGS"):
        # tests and scripts that keep away from the user's files
        import tempfile

        return Path(tempfile.gettempdir()) / f"irmap-recordings-{os.getpid()}"
    from PySide6.QtCore import QStandardPaths

    base = QStandardPaths.writableLocation(QStandardPaths.StandardLocation.AppDataLocation)
    return Path(base or Path.home() / ".irmap") / "recordings"


def new_recording_path(folder: Path) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path(folder) / f"irmap-{stamp}.irlog"
    n = 1
    while path.exists() or path.with_name(path.name + _MARKER_SUFFIX).exists():
        n += 1
        path = Path(folder) / f"irmap-{stamp}-{n}.irlog"
    return path


def _pid_alive(pid: int) -> bool:
    if sys.platform == "win32":  # os.kill(pid, 0) would end the process there
        import ctypes

        kernel32 = ctypes.windll.kernel32
        handle = kernel32.OpenProcess(0x1000, False, pid)  # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return False
        code = ctypes.c_ulong()
        ok = kernel32.GetExitCodeProcess(handle, ctypes.byref(code))
        kernel32.CloseHandle(handle)
        return bool(ok) and code.value == 259  # STILL_ACTIVE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def find_unsaved_recordings(folder: Path) -> list[dict]:
    """Recordings whose writer stopped without closing them (a crash).

    A recording in progress has a marker file ``<log>.recording`` holding the
    writer's process id; a marker whose process is gone marks a recording
    that was never closed.

    Returns
    -------
    list of dict
        ``{"path": Path, "marker": Path, "started": str, "port": str,
        "size": int}``, newest first.
    """
    folder = Path(folder)
    out = []
    if not folder.is_dir():
        return out
    for marker in folder.glob("*" + _MARKER_SUFFIX):
        try:
            info = json.loads(marker.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            info = {}
        pid = info.get("pid")
        if isinstance(pid, int) and pid != os.getpid() and _pid_alive(pid):
            continue  # another instance is still recording into it
        if isinstance(pid, int) and pid == os.getpid():
            continue
        log = marker.with_name(marker.name[: -len(_MARKER_SUFFIX)])
        if not log.exists():
            marker.unlink(missing_ok=True)
            continue
        out.append({
            "path": log,
            "marker": marker,
            "started": str(info.get("started", "")),
            "port": str(info.get("port", "")),
            "size": log.stat().st_size,
        })
    out.sort(key=lambda d: d["path"].stat().st_mtime, reverse=True)
    return out


def forget_recording_marker(info: dict) -> None:
    Path(info["marker"]).unlink(missing_ok=True)


class Recorder:
    """The ``.irlog`` being written, safe to call from the link's reader thread.

    Wraps :class:`irmap_gui.store.irlog.LogWriter`; a marker file beside the
    log says it is open (for crash recovery) until :meth:`close`.
    """

    def __init__(self, path: Path, port: str = ""):
        from irmap_gui.store.irlog import LineRecorder, LogWriter

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.marker = self.path.with_name(self.path.name + _MARKER_SUFFIX)
        self.marker.write_text(json.dumps({
            "pid": os.getpid(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "port": port,
        }), encoding="utf-8")
        self._lock = threading.Lock()
        try:
            self._writer = LogWriter(self.path, meta={"port": port, "app": "irmap-gui"})
        except BaseException:
            self.marker.unlink(missing_ok=True)
            raise
        self._lines = LineRecorder(self._writer)
        self.lines = 0

    def rx(self, data: bytes, host_t: float) -> None:
        with self._lock:
            if self._writer is not None:
                self._lines.feed(data, host_t)
                self.lines += data.count(b"\n")

    def end_of_reception(self, host_t: float | None = None) -> None:
        """Write a partial last line (the link went away mid-line)."""
        with self._lock:
            if self._writer is not None:
                self._lines.flush(time.time() if host_t is None else host_t)

    def tx(self, line: bytes, host_t: float) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.write_tx(line, host_t)

    def event(self, name: str, host_t: float | None = None, **fields) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.write_event(name, host_t, **fields)

    def close(self) -> None:
        with self._lock:
            w, self._writer = self._writer, None
            if w is not None:
                self._lines.flush(time.time())
        if w is not None:
            w.close()
            self.marker.unlink(missing_ok=True)


# --------------------------------------------------------------------------
# scan sources
# --------------------------------------------------------------------------
class ReplaySource:
    """A recorded log as a :class:`~irmap_gui.core.replay_mapper.ScanSource`.

    Sequential reads (the common case: playing, re-mapping) continue one open
    iterator instead of seeking the file for every scan. Decoded scans are
    kept (they are immutable, about 1 kB each, the first ``cache_scans`` of
    the log), so a re-map after a settings change and the scans after a
    seek's checkpoint cost mapping only, not decoding the log again.
    """

    #: Scans kept decoded: about 100 MB for the longest logs.
    CACHE_SCANS = 100_000

    def __init__(self, replay, cache_scans: int = CACHE_SCANS):
        self.replay = replay
        self.path = Path(getattr(replay, "path", ""))
        self.host_times = np.asarray(replay.scan_host_times, dtype=float)
        self._iter = None
        self._next = None
        self._cache: list[Scan | None] = [None] * max(0, min(len(self), int(cache_scans)))

    def __len__(self) -> int:
        return int(self.replay.n_scans)

    def scan(self, i: int) -> Scan:
        cached = self._cache[i] if 0 <= i < len(self._cache) else None
        if cached is not None:
            return cached
        if self._iter is None or i != self._next:
            self.close()
            self._iter = self.replay.iter_scans(i)
        try:
            s = next(self._iter)
        except StopIteration:
            self._iter = None
            raise IndexError(f"scan {i} could not be read from {self.path}") from None
        self._next = i + 1
        if 0 <= i < len(self._cache):
            self._cache[i] = s
        return s

    def close(self) -> None:
        it, self._iter = self._iter, None
        if it is not None:
            it.close()


def _play_clock(host_times: np.ndarray, max_gap_s: float = 1.0) -> np.ndarray:
    """Replay clock per scan: recorded host times with long pauses shortened.

    A log may hold a pause (a pulled cable, a paused robot); replaying it in
    real time would show nothing for minutes, so gaps longer than
    ``max_gap_s`` count as ``max_gap_s``. Unknown (NaN) times count as one
    scan period.
    """
    t = np.asarray(host_times, dtype=float)
    if t.size == 0:
        return t
    d = np.diff(t)
    d = np.where(np.isfinite(d), d, PB9_01.scan_period_s)
    d = np.clip(d, 0.0, max_gap_s)
    return np.concatenate([[0.0], np.cumsum(d)])


# --------------------------------------------------------------------------
# the worker
# --------------------------------------------------------------------------
class WorkerCommands(QObject):
    """Queued commands from the GUI to the :class:`MappingWorker`.

    Lives in the GUI thread; each signal is connected to the worker's slot of
    the same name, so emitting it runs the slot in the worker's thread.
    """

    open_port = Signal(object)        # dict: kind, port, baud, ..., world
    close_port = Signal()
    set_auto_reconnect = Signal(bool)
    set_record_on_connect = Signal(bool)
    start_recording = Signal(object)  # Path or None (a new file in the folder)
    stop_recording = Signal()
    set_recordings_dir = Signal(object)
    open_log = Signal(object)         # Path
    play = Signal(bool)
    step = Signal(int)
    seek = Signal(int)
    set_speed = Signal(object)        # float or None (as fast as possible)
    set_loop = Signal(bool)
    apply_settings = Signal(object, object, object)  # MapperSettings, corrector, spec
    drive = Signal(float, float)      # v cm/s, omega rad/s
    halt = Signal()
    list_ports = Signal()
    save_session = Signal(object, object)  # Path, Calibration (or its file) or None
    record_event = Signal(str, object)  # host event name, fields (into the recording)
    open_session = Signal(object)     # Path
    shutdown = Signal()


class MappingWorker(QObject):
    """Acquisition and mapping in one thread (see the module docstring).

    Parameters
    ----------
    settings : MapperSettings or None
        Initial mapper settings (the defaults when None).
    corrector : Corrector or None
        The range corrector (the paper's network when None).
    spec : SensorSpec
    recordings_dir : Path or None
        Where recordings go (:func:`default_recordings_dir` when None).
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
        Upper rate of map patches and position signals.
    slice_s : float
        Longest uninterrupted piece of work before commands are handled again.
    rest_ms : int
        Pause between slices of a long job, so the GUI thread gets the
        interpreter lock without waiting.

    Signals
    -------
    connected(str)
        The link is open; the argument names the port.
    disconnected(str, bool)
        The link closed or was lost: the reason, and whether the user asked
        for it (False: a pulled cable, a failed open).
    reconnecting(str)
        A lost link is being re-opened (auto-reconnect).
    identity_received(dict)
        The device said who it is (``$ID``).
    scan_mapped(int)
        Scans mapped so far (at most ``publish_hz`` per second).
    log_opened(dict)
        A log was opened for replay: ``path``, ``n_scans``, ``duration_s``,
        ``problems``.
    replay_position_changed(int, float)
        Scans mapped and the replay time (s from the first scan).
    playing_changed(bool)
    replay_finished()
    job_progress(str, int, int)
        A long job (``"remap"``, ``"seek"``) advanced: done, total; total 0
        when it ended.
    recording_changed(bool, str)
        Recording on or off, and the log's path.
    stats_updated(dict)
        Link and mapper health (about twice a second).
    ports_listed(list)
        Result of a ``list_ports`` command: dicts with ``port``,
        ``description``.
    error_occurred(str)
        Something went wrong; the text says what and where.
    message_logged(str, str)
        Level (``info``, ``warning``) and text for the message log.
    drive_state_changed(bool)
        Driving commands are possible (connected live) or not.
    scan_received(object)
        Every scan assembled from the live link (a ``core.scan.Scan``), for
        the calibration wizard.
    session_saved(str), session_loaded(dict)
    finished()
        The worker shut down; its thread may end.
    """

    connected = Signal(str)
    disconnected = Signal(str, bool)
    reconnecting = Signal(str)
    identity_received = Signal(dict)
    scan_mapped = Signal(int)
    log_opened = Signal(dict)
    replay_position_changed = Signal(int, float)
    playing_changed = Signal(bool)
    replay_finished = Signal()
    job_progress = Signal(str, int, int)
    recording_changed = Signal(bool, str)
    stats_updated = Signal(dict)
    ports_listed = Signal(list)
    error_occurred = Signal(str)
    message_logged = Signal(str, str)
    drive_state_changed = Signal(bool)
    session_saved = Signal(str)
    session_loaded = Signal(dict)
    scan_received = Signal(object)
    finished = Signal()

    def __init__(self, settings=None, corrector=None, spec: SensorSpec = PB9_01, *,
                 recordings_dir: Path | None = None, start_virtual=None,
                 virtual_speed: float = 1.0, port_lister=None, link_factory=None,
                 checkpoint_interval: int = 200, publish_hz: float = 60.0,
                 slice_s: float = 0.016, rest_ms: int = 4, reconnect_interval_s: float = 0.5):
        super().__init__()
        from irmap_gui.core.corrector import PAPER_CORRECTOR
        from irmap_gui.core.mapper import MapperSettings

        self._settings = settings if settings is not None else MapperSettings()
        self._corrector = corrector if corrector is not None else PAPER_CORRECTOR
        self._spec = spec
        self._recordings_dir = Path(recordings_dir) if recordings_dir else default_recordings_dir()
        self._start_virtual = start_virtual
        self._virtual_speed = float(virtual_speed)
        self._port_lister = port_lister
        self._link_factory = link_factory
        self._checkpoint_interval = int(checkpoint_interval)
        self._publish_period = 1.0 / float(publish_hz)
        self._slice_s = float(slice_s)
        self._rest_ms = int(rest_ms)
        self._reconnect_interval_s = float(reconnect_interval_s)

        self.stop_event = threading.Event()
        self._shut_down = False
        self._last_failure: dict = {}
        self._inbox: collections.deque = collections.deque()
        self._timer: QTimer | None = None

        # link
        self._link = None
        self._virtual = None
        self._port_spec: dict | None = None
        self._link_up = False
        self._auto_reconnect = True
        self._record_on_connect = True
        self._next_reconnect = None
        self._decoder = None
        self._assembler = None
        self.identity: dict | None = None

        # recording
        self._recorder: Recorder | None = None

        # mapping
        self._mode = "idle"          # idle | live | replay
        self._source = ScanList()
        self._cm = CheckpointedMapper(self._make_mapper, self._source,
                                      interval=self._checkpoint_interval)
        self._target = 0
        self._seek_gen = None
        self._seek_target = None
        self._job = None             # (kind, total) of the running long job
        self._traj = np.full((0, 4), np.nan)  # t_s, x_cm, y_cm, theta_rad per scan

        # replay
        self._playing = False
        self._speed: float | None = 1.0
        self._loop = False
        self._clock = np.zeros(0)
        self._anchor = (0.0, 0)      # (wall time, scan index) when play started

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
        self._last_stats = time.monotonic()
        self._stats_window = (time.monotonic(), 0, 0, 0)
        self._rejected_base = 0

    # -- lifecycle -------------------------------------------------------
    @Slot()
    def start(self) -> None:
        """Start the worker's timer (call in the worker's thread)."""
        self._timer = QTimer(self)
        self._timer.setInterval(10)
        self._timer.timeout.connect(self._pump)
        self._timer.start()

    def connect_commands(self, commands: WorkerCommands) -> None:
        """Connect each command signal to the slot of the same name."""
        for name in ("open_port", "close_port", "set_auto_reconnect", "set_record_on_connect",
                     "start_recording", "stop_recording", "set_recordings_dir", "open_log",
                     "play", "step", "seek", "set_speed", "set_loop", "apply_settings",
                     "drive", "halt", "list_ports", "save_session", "open_session", "record_event",
                     "shutdown"):
            getattr(commands, name).connect(getattr(self, "do_" + name))

    def request_stop(self) -> None:
        """Ask the worker to stop; safe from any thread (sets the stop event)."""
        self.stop_event.set()

    @Slot()
    def do_shutdown(self) -> None:
        self.stop_event.set()
        self._shutdown_now()

    def _shutdown_now(self) -> None:
        if self._shut_down:
            return
        self._shut_down = True
        timer, self._timer = self._timer, None
        if timer is not None:
            timer.stop()
            shiboken6.delete(timer)  # here, in its own thread
        self._close_link("application closed", user=True)
        self._stop_recording()
        self._close_source()
        thread = QThread.currentThread()
        app = QCoreApplication.instance()
        if app is not None and thread is self.thread() and thread is not app.thread():
            # hand the object back so that it can be deleted from the GUI thread
            self.moveToThread(app.thread())
        self.finished.emit()
        if thread is not None and app is not None and thread is not app.thread():
            thread.quit()

    # -- mapper ----------------------------------------------------------
    def _make_mapper(self):
        from irmap_gui.core.mapper import Mapper

        return Mapper(self._settings, corrector=self._corrector, spec=self._spec)

    @property
    def settings(self):
        return self._settings

    @property
    def mapper(self):
        """The mapper (worker thread only; tests read it after the thread ended)."""
        return self._cm.mapper

    # -- the pump --------------------------------------------------------
    def _pump(self) -> None:
        if self.stop_event.is_set():
            self._shutdown_now()
            return
        try:
            self._pump_once()
        except Exception as exc:  # a bug or a bad scan must not kill the worker or loop hot
            self._seek_gen = None
            self._report_failure(exc)
            if self._timer is not None:
                self._timer.setInterval(10)

    def _pump_once(self) -> None:
        t0 = time.monotonic()
        deadline = t0 + self._slice_s
        self._drain_inbox()
        if self._next_reconnect is not None and t0 >= self._next_reconnect:
            self._try_reconnect()
        try:
            busy = self._advance(deadline)
        except Exception as exc:
            busy = False
            self._seek_gen = None
            self._report_failure(exc)
        now = time.monotonic()
        if busy or now - self._last_publish >= self._publish_period:
            self._publish()  # before resting: the GUI finds the newest map whenever it looks
        if not busy and self._position_sent != (self._mode, self._cm.position):
            self._publish(force=True)  # at rest: the last map and position, whatever the rate
        if now - self._last_stats >= 0.5:
            self._emit_stats(now)
        if self._timer is not None:
            # busy: come back almost at once, but leave the interpreter to the
            # GUI thread for a moment between slices (the GIL is shared); and
            # longer while the GUI is late taking patches, so that "as fast as
            # possible" still leaves it time to draw (but a GUI that takes
            # nothing at all does not hold mapping back)
            rest = self._rest_ms
            if busy and 0.045 < now - self._last_take < 0.25:
                rest = max(rest, 12)  # the GUI's ~30 Hz take is late: it is starved
            self._timer.setInterval(rest if busy else 10)

    def _report_failure(self, exc: BaseException) -> None:
        """Say once (per message, per 5 s) that mapping failed; stop playing."""
        text = f"mapping failed at scan {self._cm.position}: {type(exc).__name__}: {exc}"
        key = f"{type(exc).__name__}: {exc}"
        now = time.monotonic()
        if self._last_failure.get(key, -1e9) + 5.0 <= now:
            self._last_failure[key] = now
            import traceback

            traceback.print_exception(exc, file=sys.stderr)
            self.error_occurred.emit(text)
        if self._mode == "replay":
            self._target = self._cm.position  # stay here; live mode goes on with the next scan
            if self._playing:
                self._playing = False
                self.playing_changed.emit(False)
        if self._job is not None:
            self.job_progress.emit(self._job[0], self._job[1], 0)
        self._job = None

    def _drain_inbox(self) -> None:
        while self._inbox:
            item = self._inbox.popleft()
            if item[0] == "frames":
                self._feed(item[1], item[2])
            elif item[0] == "ev":
                self._on_link_event_worker(item[1])

    def _feed(self, frames: list, host_t: float) -> None:
        from irmap_gui.device.protocol import IdentityFrame

        if self._assembler is None:
            return
        for frame in frames:
            self._frames += 1
            if isinstance(frame, IdentityFrame):
                self.identity = _frame_dict(frame)
                self.identity_received.emit(dict(self.identity))
            for scan in self._assembler.push(frame, host_t):
                if not math.isfinite(scan.host_t_s):
                    scan = replace(scan, host_t_s=host_t)
                self._arrivals.append((scan.t_s, scan.host_t_s, scan.seq))
                self.scan_received.emit(scan)
                if self._mode == "live":
                    self._source.append(scan)
                    self._target = len(self._source)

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
        done = total = 0
        finished = True
        for done, total in self._seek_gen:
            self._after_step()
            now = time.monotonic()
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
                self.job_progress.emit(kind, jtotal, 0)
            elif time.monotonic() - self._last_job_signal >= 0.1:
                self._last_job_signal = time.monotonic()
                self.job_progress.emit(kind, self._cm.position, jtotal)
        return not finished or (self._mode == "replay" and self._playing and self._speed is None)

    def _after_step(self) -> None:
        cm = self._cm
        self._steps += 1
        if cm.grid_replaced:
            cm.grid_replaced = False
            self._dirty_full = True
        region = cm.last_region
        if region is not None:
            r = _region_tuple(region)
            if r[1] > r[0] and r[3] > r[2]:
                self._dirty = _union(self._dirty, r)
        scan = cm.last_scan
        if scan is not None and scan.pose is not None:
            i = cm.position - 1
            if i >= len(self._traj):
                grown = np.full((max(2 * len(self._traj), i + 1, 256), 4), np.nan)
                grown[: len(self._traj)] = self._traj
                self._traj = grown
            self._traj[i] = (scan.t_s, scan.pose.x_cm, scan.pose.y_cm, scan.pose.theta_rad)
        g = cm.mapper.grid
        sig = (g.log_odds.shape, float(g.x0_cm), float(g.y0_cm), float(g.cell_cm))
        if sig != self._grid_sig:
            self._grid_sig = sig
            self._dirty_full = True
        self._meta_dirty = True

    # -- publishing ------------------------------------------------------
    def take_patch(self) -> MapPatch | None:
        """The newest map patch, or None; called from the GUI thread.

        The patch covers every change since the previous call.
        """
        with self._mail_lock:
            p, self._mailbox = self._mailbox, None
        self._last_take = time.monotonic()
        return p

    def _publish(self, force: bool = False) -> None:
        if not (self._meta_dirty or self._dirty is not None or self._dirty_full) and not force:
            return
        with self._mail_lock:
            prev, self._mailbox = self._mailbox, None
        g = self._cm.mapper.grid
        H, W = g.log_odds.shape
        full = self._dirty_full or (prev is not None and prev.grid_changed)
        region = None if full else _union(prev.region if prev is not None else None, self._dirty)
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
            corrected = self._corrected(raw)
            points = self._scan_points(pose, corrected) if pose is not None else None
        n = min(self._cm.position, len(self._traj))
        traj = self._traj[:n, 1:3]
        traj = traj[np.isfinite(traj[:, 0])] if n else np.zeros((0, 2))
        local_region, local = _local_map(self._cm.mapper)
        patch = MapPatch(
            version=self._version, scan_index=self._cm.position, region=region,
            log_odds=lo, counts=counts, grid_shape=(H, W), cell_cm=float(g.cell_cm),
            x0_cm=float(g.x0_cm), y0_cm=float(g.y0_cm), grid_changed=full, pose=pose,
            trajectory=traj.copy(), scan_points=points, raw_ranges_cm=raw,
            corrected_ranges_cm=corrected, local_region=local_region, local_log_odds=local,
        )
        with self._mail_lock:
            self._mailbox = patch
        self._dirty = None
        self._dirty_full = False
        self._meta_dirty = False
        self._last_publish = time.monotonic()
        # position signals at most ~15 a second: each is an event for the GUI
        if self._last_publish - self._last_position_signal >= 0.066 or force:
            self._signal_position()

    def _signal_position(self) -> None:
        self._last_position_signal = time.monotonic()
        self._position_sent = (self._mode, self._cm.position)
        self.scan_mapped.emit(self._cm.position)
        if self._mode == "replay":
            self.replay_position_changed.emit(self._cm.position, self._time_of(self._cm.position))

    def _corrected(self, raw_cm: np.ndarray) -> np.ndarray:
        if getattr(self._settings, "correction", "nn") == "raw":
            return raw_cm.copy()
        try:
            with np.errstate(all="ignore"):
                out = np.asarray(self._corrector.correct_cm(raw_cm), dtype=float)
        except Exception:  # reported by the mapping step that uses the same corrector
            out = np.full(raw_cm.shape, np.nan)
        return out if out.shape == raw_cm.shape else np.full(raw_cm.shape, np.nan)

    def _scan_points(self, pose: Pose, corrected_cm: np.ndarray) -> np.ndarray:
        mount = getattr(self._settings, "mount", None) or self._spec.mount
        c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
        sx = pose.x_cm + c * mount.x_cm - s * mount.y_cm
        sy = pose.y_cm + s * mount.x_cm + c * mount.y_cm
        angles = self._spec.beam_angles_rad + pose.theta_rad + mount.theta_rad
        r = corrected_cm
        r_max = float(getattr(self._settings, "r_max_cm", self._spec.max_range_cm))
        ok = np.isfinite(r) & (r > 0) & (r < r_max)
        return np.column_stack([sx + r[ok] * np.cos(angles[ok]), sy + r[ok] * np.sin(angles[ok])])

    # -- statistics ------------------------------------------------------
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
        stats.update(_decoder_stats(getattr(self._link, "decoder", None)))
        stats.update(_assembler_stats(self._assembler))
        stats.update(_period_stats(self._arrivals, self._spec.scan_period_s))
        self._stats_window = (now, self._frames, self._steps, self._rx_bytes)
        self._last_stats = now
        self.stats_updated.emit(stats)

    # -- link ------------------------------------------------------------
    def _on_bytes(self, data: bytes, host_t: float | None = None) -> None:
        """Link reader thread: the bytes go to disk at once, before framing."""
        host_t = time.time() if host_t is None else host_t
        self._rx_bytes += len(data)
        rec = self._recorder
        if rec is not None:
            try:
                rec.rx(bytes(data), host_t)
            except (OSError, ValueError) as exc:
                self._inbox.append(("ev", {"kind": "record_error", "reason": str(exc)}))

    def _on_frames(self, frames: list, host_t: float) -> None:
        """Link reader thread: decoded frames go to the worker's thread."""
        self._inbox.append(("frames", list(frames), host_t))

    def _on_event(self, event) -> None:
        """Link reader thread: events go to the worker's thread."""
        self._inbox.append(("ev", event))

    def _on_link_event_worker(self, event) -> None:
        kind, reason = _event_kind(event)
        if kind == "record_error":
            self.error_occurred.emit(f"recording stopped: {reason}")
            self._stop_recording()
        elif kind == "disconnected":
            self._lost_link(reason or "the device went away")
        elif kind == "connected":
            pass  # we announce connections ourselves once open() returned
        elif kind == "silent":
            self.message_logged.emit("warning", f"the device is silent: {reason or 'no valid frame for 3 scan periods'}")
        elif kind == "error":
            self.error_occurred.emit(reason or "serial link error")

    @Slot(object)
    def do_open_port(self, port_spec: dict) -> None:
        self._close_link("switching port", user=True)
        self._stop_recording()
        self._leave_replay()
        self._port_spec = dict(port_spec)
        try:
            if port_spec.get("kind") == "virtual":
                world = port_spec.get("world", "lecture_room")
                start = self._start_virtual
                if start is None:
                    from irmap_gui.device.virtual_port import start_pty as start
                self._virtual = start(world, seed=int(port_spec.get("seed", 0)),
                                      speed=float(port_spec.get("speed", self._virtual_speed)))
                self._port_spec["port"] = str(self._virtual.path)
                self._port_spec["label"] = VIRTUAL_ROBOTS.get(world, f"Virtual PB9-01 — {world}")
        except Exception as exc:  # the simulator failed to start: say so, keep running
            self.error_occurred.emit(f"could not start the virtual robot: {exc}")
            self._port_spec = None
            self.disconnected.emit(str(exc), False)
            return
        self._close_source()
        self._source = ScanList()
        self._traj = np.full((0, 4), np.nan)
        self._cm = CheckpointedMapper(self._make_mapper, self._source,
                                      interval=self._checkpoint_interval)
        self._seek_gen = None
        self._target = 0
        self._mode = "live"
        self._dirty_full = True
        if self._record_on_connect:
            self._start_recording(None)
        if not self._open_link():
            if self._auto_reconnect and self._virtual is None:
                self._schedule_reconnect()  # the device may be plugged in soon
            else:
                self._close_link("could not open the port", user=False)
                self._stop_recording()
                self._mode = "idle"

    def _new_link(self, spec: dict):
        """Open the port of ``spec`` (raises the link's clear error when it cannot)."""
        factory = self._link_factory
        if factory is None:
            from irmap_gui.device.link import SerialLink as factory
        kw = {k: spec[k] for k in ("baud", "bytesize", "parity", "stopbits") if k in spec}
        return factory(spec["port"], on_bytes=self._on_bytes, on_event=self._on_event,
                       on_frames=self._on_frames, scan_period_s=self._spec.scan_period_s, **kw)

    def _open_link(self) -> bool:
        from irmap_gui.device.assembler import ScanAssembler

        spec = self._port_spec
        if spec is None:
            return False
        self._assembler = ScanAssembler(self._spec)
        try:
            link = self._new_link(spec)
        except Exception as exc:  # UserError from the link names the port and the fix
            self._link = None
            self._link_up = False
            text = str(exc)
            self.error_occurred.emit(text if spec["port"] in text else f"could not open {spec['port']}: {text}")
            return False
        self._link = link
        self._up(spec, reconnect=False)
        return True

    def _up(self, spec: dict, reconnect: bool) -> None:
        self._link_up = True
        self._next_reconnect = None
        label = spec.get("label") or spec["port"]
        if self._recorder is not None:
            self._recorder.event("connected", port=spec["port"], reconnect=reconnect)
        self.connected.emit(label)
        self.drive_state_changed.emit(True)
        try:
            # ask who it is (a device that was already streaming sent $ID before
            # we listened) and make sure it streams
            self._send(_command_line("IDENT"))
            self._send(_command_line("START"))
        except Exception as exc:
            self.error_occurred.emit(f"could not send to {spec['port']}: {exc}")

    def _lost_link(self, reason: str) -> None:
        if not self._link_up:
            return
        self._link_up = False
        self._drain_inbox_frames()
        self._flush_assembler()
        if self._recorder is not None:
            self._recorder.end_of_reception()
            self._recorder.event("disconnected", reason=reason)
        self.drive_state_changed.emit(False)
        self.disconnected.emit(reason, False)
        if self._auto_reconnect and self._port_spec is not None:
            self._schedule_reconnect()
        else:
            self._end_live()

    def _drain_inbox_frames(self) -> None:
        """Take the frames that arrived before the link went (events wait their turn)."""
        keep = []
        while self._inbox:
            item = self._inbox.popleft()
            if item[0] == "frames":
                self._feed(item[1], item[2])
            else:
                keep.append(item)
        self._inbox.extendleft(reversed(keep))

    def _flush_assembler(self) -> None:
        if self._assembler is None:
            return
        for scan in self._assembler.flush_scans():
            if self._mode == "live":
                self._source.append(scan)
                self._target = len(self._source)

    def _schedule_reconnect(self) -> None:
        self._next_reconnect = time.monotonic() + self._reconnect_interval_s
        self.reconnecting.emit(self._port_spec.get("label") or self._port_spec["port"])

    def _try_reconnect(self) -> None:
        from irmap_gui.device.assembler import ScanAssembler

        self._next_reconnect = None
        spec = self._port_spec
        if spec is None:
            return
        if "://" not in spec["port"] and not os.path.exists(spec["port"]):
            self._next_reconnect = time.monotonic() + self._reconnect_interval_s
            return
        # failures while retrying are expected (the cable is still out): stay quiet
        try:
            if self._link is not None and hasattr(self._link, "reconnect"):
                self._link.reconnect()
            else:
                self._link = self._new_link(spec)
        except Exception:
            self._next_reconnect = time.monotonic() + self._reconnect_interval_s
            return
        self._assembler = ScanAssembler(self._spec)
        self._up(spec, reconnect=True)

    def _drop_link_object(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            try:
                link.close()
            except Exception:
                pass

    def _stop_virtual(self) -> None:
        v, self._virtual = self._virtual, None
        if v is not None:
            try:
                v.stop()
            except Exception:
                pass

    def _close_link(self, reason: str, user: bool) -> None:
        was_up = self._link_up
        self._next_reconnect = None
        self._link_up = False
        if self._link is not None and was_up:
            try:
                self._send(_halt_line())
            except Exception:
                pass
        self._drop_link_object()  # joins the reader: nothing more arrives
        self._drain_inbox_frames()
        self._flush_assembler()
        self._stop_virtual()
        spec, self._port_spec = self._port_spec, None
        if spec is not None:
            if self._recorder is not None:
                self._recorder.event("disconnected", reason=reason)
            self.drive_state_changed.emit(False)
            self.disconnected.emit(reason, user)
            self._end_live()

    def _end_live(self) -> None:
        """The live session is over: its scans stay browsable like a replay."""
        if self._mode == "live" and len(self._source) == 0:
            self._mode = "idle"
        elif self._mode == "live":
            self._mode = "replay"
            self._playing = False
            self._clock = _play_clock(np.array([s.host_t_s for s in self._source._scans]))
            self.log_opened.emit({"path": "", "n_scans": len(self._source),
                                  "duration_s": float(self._clock[-1]) if len(self._clock) else 0.0,
                                  "problems": [], "live": True})
            self.replay_position_changed.emit(self._cm.position, self._time_of(self._cm.position))

    @Slot()
    def do_close_port(self) -> None:
        self._close_link("disconnected by the user", user=True)
        self._stop_recording()

    @Slot(bool)
    def do_set_auto_reconnect(self, on: bool) -> None:
        self._auto_reconnect = bool(on)
        if not on and self._next_reconnect is not None:
            self._next_reconnect = None
            self._end_live()

    @Slot(bool)
    def do_set_record_on_connect(self, on: bool) -> None:
        self._record_on_connect = bool(on)

    @Slot(object)
    def do_list_ports(self) -> None:
        lister = self._port_lister
        try:
            if lister is None:
                from irmap_gui.device.link import list_ports as lister
            ports = [_port_dict(p) for p in lister()]
        except Exception as exc:
            msg = f"could not list serial ports: {exc}"
            if msg != getattr(self, "_list_error", None):  # once, not every rescan
                self.error_occurred.emit(msg)
            self._list_error = msg
            ports = []
        else:
            self._list_error = None
        self.ports_listed.emit([p for p in ports if p is not None])

    # -- driving ---------------------------------------------------------
    def _send(self, line: bytes) -> None:
        link = self._link
        if link is None or not self._link_up:
            return
        link.send_command(line)
        if self._recorder is not None and not getattr(link, "records_tx", False):
            self._recorder.tx(line, time.time())

    @Slot(float, float)
    def do_drive(self, v_cm_s: float, omega_rad_s: float) -> None:
        from irmap_gui.device import protocol

        if not (math.isfinite(v_cm_s) and math.isfinite(omega_rad_s)):
            return
        try:
            self._send(protocol.cmd_drive(int(round(v_cm_s * 10.0)),
                                             int(round(math.degrees(omega_rad_s) * 1000.0))))
        except Exception as exc:
            self.error_occurred.emit(f"drive command failed: {exc}")

    @Slot()
    def do_halt(self) -> None:
        try:
            self._send(_halt_line())
        except Exception as exc:
            self.error_occurred.emit(f"stop command failed: {exc}")

    # -- recording -------------------------------------------------------
    @Slot(object)
    def do_start_recording(self, path) -> None:
        if self._mode != "live":
            self.error_occurred.emit("recording needs a connected device")
            self.recording_changed.emit(False, "")
            return
        self._start_recording(path)

    def _start_recording(self, path) -> None:
        if self._recorder is not None:
            return
        try:
            path = Path(path) if path else new_recording_path(self._recordings_dir)
            port = (self._port_spec or {}).get("port", "")
            self._recorder = Recorder(path, port=port)
            if self.identity is not None:
                self._recorder.event("note", text="identity: " + json.dumps(self.identity))
        except OSError as exc:
            self._recorder = None
            self.error_occurred.emit(f"could not start recording: {exc}")
            self.recording_changed.emit(False, "")
            return
        self.recording_changed.emit(True, str(path))
        self.message_logged.emit("info", f"Recording to {path}")

    @Slot()
    def do_stop_recording(self) -> None:
        self._stop_recording()

    def _stop_recording(self) -> None:
        rec, self._recorder = self._recorder, None
        if rec is None:
            return
        try:
            rec.close()
        except OSError as exc:
            self.error_occurred.emit(f"closing the recording {rec.path} failed: {exc}")
        self._last_recording = rec.path
        self.recording_changed.emit(False, str(rec.path))
        self.message_logged.emit("info", f"recording saved: {rec.path}")

    @Slot(str, object)
    def do_record_event(self, name: str, fields) -> None:
        """A host event (calibration stations, notes) into the recording."""
        if self._recorder is None:
            return
        try:
            self._recorder.event(str(name), **dict(fields or {}))
        except (OSError, ValueError, TypeError) as exc:
            self.error_occurred.emit(f"could not write the event {name} to the recording: {exc}")

    @Slot(object)
    def do_set_recordings_dir(self, path) -> None:
        self._recordings_dir = Path(path)

    # -- replay ----------------------------------------------------------
    @Slot(object)
    def do_open_log(self, path) -> None:
        from irmap_gui.store.replay import Replay

        path = Path(path)
        self._close_link("opened a log", user=True)
        self._stop_recording()
        try:
            replay = Replay(path, self._spec)
            source = ReplaySource(replay)
        except Exception as exc:
            self.error_occurred.emit(f"could not open {path}: {exc}")
            return
        problems = [str(p) for p in (getattr(replay, "problems", None) or [])]
        for p in problems[:20]:
            self.message_logged.emit("warning", p)
        if len(source) == 0:
            self.error_occurred.emit(f"{path}: the log holds no scans")
        self._close_source()
        self._source = source
        self._traj = np.full((0, 4), np.nan)
        self._cm = CheckpointedMapper(self._make_mapper, source, interval=self._checkpoint_interval)
        self._seek_gen = None
        self._target = 0
        self._mode = "replay"
        self._playing = False
        self._clock = _play_clock(source.host_times)
        self._dirty_full = True
        self.log_opened.emit({"path": str(path), "n_scans": len(source),
                              "duration_s": float(self._clock[-1]) if len(self._clock) else 0.0,
                              "problems": problems, "live": False})
        self.replay_position_changed.emit(0, 0.0)
        self.playing_changed.emit(False)

    def _close_source(self) -> None:
        close = getattr(self._source, "close", None)
        if close is not None:
            close()

    def _leave_replay(self) -> None:
        if self._playing:
            self._playing = False
            self.playing_changed.emit(False)

    def _time_of(self, position: int) -> float:
        if len(self._clock) == 0:
            return 0.0
        return float(self._clock[min(max(position - 1, 0), len(self._clock) - 1)])

    def _play_target(self) -> int:
        n = len(self._source)
        if self._speed is None:
            return n
        wall0, i0 = self._anchor
        t_play = self._clock[min(i0, len(self._clock) - 1)] + (time.monotonic() - wall0) * self._speed \
            if len(self._clock) else 0.0
        # scans whose replay time has come (scan i is due at clock[i])
        return max(int(np.searchsorted(self._clock, t_play, side="right")), self._cm.position
                   if self._seek_gen is None else self._target)

    def _replay_end(self) -> None:
        if self._loop and len(self._source) > 0:
            self._target = 0
            self._anchor = (time.monotonic(), 0)
            self._seek_gen = None
            # restart: the first scan is due now
            self._cm.seek(0)
            self._after_step()
            return
        self._playing = False
        self.playing_changed.emit(False)
        self._publish(force=True)
        self.replay_finished.emit()

    @Slot(bool)
    def do_play(self, on: bool) -> None:
        if self._mode != "replay":
            self.playing_changed.emit(False)
            return
        if on and self._cm.position >= len(self._source):
            self._target = 0  # play again from the start
        self._playing = bool(on)
        self._anchor = (time.monotonic(), min(self._target, max(len(self._clock) - 1, 0)))
        self.playing_changed.emit(self._playing)

    @Slot(int)
    def do_step(self, delta: int) -> None:
        if self._mode != "replay":
            return
        self._leave_replay()
        self._target = max(0, min(self._target + int(delta), len(self._source)))

    @Slot(int)
    def do_seek(self, index: int) -> None:
        if self._mode != "replay":
            return
        self._target = max(0, min(int(index), len(self._source)))
        self._anchor = (time.monotonic(), min(self._target, max(len(self._clock) - 1, 0)))
        if abs(self._target - self._cm.position) > self._checkpoint_interval:
            self._job = ("seek", self._target)

    @Slot(object)
    def do_set_speed(self, speed) -> None:
        self._speed = None if speed is None else float(speed)
        self._anchor = (time.monotonic(), min(self._cm.position, max(len(self._clock) - 1, 0)))

    @Slot(bool)
    def do_set_loop(self, on: bool) -> None:
        self._loop = bool(on)

    # -- sessions --------------------------------------------------------
    def _log_path(self) -> Path | None:
        if self._recorder is not None:
            return self._recorder.path
        if isinstance(self._source, ReplaySource):
            return self._source.path
        return getattr(self, "_last_recording", None)

    def trajectory(self) -> np.ndarray:
        """(N, 4) t_s, x_cm, y_cm, theta_rad of the mapped scans that had a pose."""
        t = self._traj[: min(self._cm.position, len(self._traj))]
        return t[np.isfinite(t[:, 1])].copy()

    @Slot(object, object)
    def do_save_session(self, path, calibration_path) -> None:
        from irmap_gui.store.session import save_session, session_from_run

        log = self._log_path()
        if log is None or not Path(log).exists():
            self.error_occurred.emit("nothing to save: the map has no log behind it "
                                     "(record while connected, or open a log)")
            return
        try:
            cal = calibration_path if not isinstance(calibration_path, (str, os.PathLike)) else None
            if isinstance(calibration_path, (str, os.PathLike)) and str(calibration_path):
                from irmap_gui.core.calibration import Calibration

                cal = Calibration.load(calibration_path)
            session = session_from_run(Path(log), self._cm.mapper, self.trajectory(),
                                       settings=self._settings, calibration=cal,
                                       scan_index=self._cm.position)
            out = save_session(Path(path), session)
        except Exception as exc:  # the store's messages name the file and the member
            self.error_occurred.emit(f"could not save the session {path}: {exc}")
            return
        self.session_saved.emit(str(out))

    @Slot(object)
    def do_open_session(self, path) -> None:
        from irmap_gui.core.mapper import MapperSettings
        from irmap_gui.store.session import calibration_from_dict, load_session

        path = Path(path)
        try:
            session = load_session(path)
            settings = MapperSettings.from_dict(session.settings) if session.settings else MapperSettings()
            cal = calibration_from_dict(session.calibration, path) if session.calibration else None
            log_path = self._recordings_dir / f"{path.stem}.session.irlog"
            log_path.parent.mkdir(parents=True, exist_ok=True)
            if not log_path.exists() or log_path.read_bytes() != session.log_bytes:
                atomic_write_bytes(log_path, session.log_bytes)  # never a half-copied log
        except Exception as exc:
            self.error_occurred.emit(f"could not open the session {path}: {exc}")
            return
        self._settings = settings
        if cal is not None:
            self._corrector = cal.corrector
            self._spec = replace(self._spec, sigma_coeffs=tuple(cal.sigma_coeffs))
        self.do_open_log(log_path)
        if self._mode != "replay":
            return
        self._target = min(int(session.scan_index), len(self._source))
        self._job = ("seek", self._target)
        self.session_loaded.emit({"path": str(path), "settings": settings, "calibration": cal,
                                  "scan_index": int(session.scan_index)})

    # -- settings --------------------------------------------------------
    @Slot(object, object, object)
    def do_apply_settings(self, settings, corrector, spec) -> None:
        """New mapper settings: re-map everything loaded up to where we were."""
        try:
            settings.validate()
        except (ValueError, TypeError) as exc:
            self.error_occurred.emit(f"mapper settings rejected: {exc}")
            return
        self._settings = settings
        if corrector is not None:
            self._corrector = corrector
        if spec is not None:
            self._spec = spec
        target = max(self._target, self._cm.position)
        try:
            self._cm.reset(self._make_mapper)
        except Exception as exc:
            self.error_occurred.emit(f"mapper settings rejected: {exc}")
            return
        self._seek_gen = None
        self._target = target
        self._dirty_full = True
        self._grid_sig = None
        if target > 0:
            self._job = ("remap", target)
            self.job_progress.emit("remap", 0, target)


# --------------------------------------------------------------------------
# helpers that adapt the lower layers' objects to plain values
# --------------------------------------------------------------------------
def _region_tuple(region) -> tuple:
    if hasattr(region, "row0"):
        return (int(region.row0), int(region.row1), int(region.col0), int(region.col1))
    r = tuple(int(v) for v in region)
    return r


def _frame_dict(frame) -> dict:
    if hasattr(frame, "_asdict"):
        d = frame._asdict()
    elif hasattr(frame, "__dataclass_fields__"):
        d = {k: getattr(frame, k) for k in frame.__dataclass_fields__}
    else:
        d = dict(vars(frame))
    return {k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in d.items()}


def _event_kind(event) -> tuple[str, str]:
    if isinstance(event, str):
        return event, ""
    if isinstance(event, dict):
        return str(event.get("kind", event.get("type", ""))), str(event.get("reason", event.get("message", "")) or "")
    kind = getattr(event, "kind", None) or getattr(event, "type", None) or getattr(event, "name", "")
    reason = getattr(event, "reason", None) or getattr(event, "message", None) or ""
    return str(kind), str(reason)


def _port_dict(p) -> dict | None:
    if isinstance(p, str):
        return {"port": p, "description": p}
    if isinstance(p, dict):
        return {"port": str(p.get("port", p.get("device", ""))),
                "description": str(p.get("description", "")), **p}
    port = getattr(p, "device", None) or getattr(p, "port", None) or getattr(p, "path", None)
    if port is None:
        return None
    d = {"port": str(port), "description": str(getattr(p, "description", "") or "")}
    for k in ("kind", "world", "virtual"):
        if hasattr(p, k):
            d[k] = getattr(p, k)
    return d


def _decoder_stats(decoder) -> dict:
    if decoder is None:
        return {"bad_frames": 0, "crc_failures": 0, "rejected": {}}
    stats = decoder.stats
    rejected = dict(stats.rejected)
    return {"bad_frames": int(stats.bad_frames),
            "crc_failures": int(rejected.get("crc_mismatch", 0) + rejected.get("bad_checksum_syntax", 0)),
            "rejected": rejected}


def _assembler_stats(assembler) -> dict:
    if assembler is None:
        return {"dropped_scans": 0, "out_of_order_scans": 0, "scans_without_pose": 0}
    st = assembler.stats
    return {"dropped_scans": int(st.dropped), "out_of_order_scans": int(st.out_of_order),
            "scans_without_pose": int(st.without_pose)}


def _period_stats(arrivals, nominal_s: float) -> dict:
    """Scan period (device clock) and arrival jitter (host clock), in ms."""
    if len(arrivals) < 3:
        return {"scan_period_ms": float("nan"), "jitter_ms": float("nan"),
                "nominal_period_ms": nominal_s * 1000.0}
    a = np.asarray(arrivals, dtype=float)
    dev = np.diff(a[:, 0])
    host = np.diff(a[:, 1])
    dev = dev[np.isfinite(dev) & (dev > 0)]
    host = host[np.isfinite(host)]
    return {
        "scan_period_ms": float(np.median(dev) * 1000.0) if dev.size else float("nan"),
        "jitter_ms": float(np.std(host - nominal_s) * 1000.0) if host.size else float("nan"),
        "nominal_period_ms": nominal_s * 1000.0,
    }


def _local_map(mapper):
    """The mapper's last local map (evidence of the newest scan): (region, values)."""
    try:
        region, values = mapper.local_map()
    except (AttributeError, TypeError, ValueError):
        return None, None
    if region is None or values is None:
        return None, None
    return _region_tuple(region), np.asarray(values, dtype=float)


def _command_line(name: str, *args: int) -> bytes:
    from irmap_gui.device import protocol

    return protocol.encode_command(name, *args)


def _halt_line() -> bytes:
    from irmap_gui.device import protocol

    return protocol.cmd_halt()
