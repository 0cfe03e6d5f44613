"""The mapping worker: the Qt shell that runs the :class:`~irmap_gui.pipeline.Pipeline` in a thread.

:class:`MappingWorker` is a ``QObject`` moved to a ``QThread``. It holds a
:class:`~irmap_gui.pipeline.Pipeline` (serial I/O, recording, decoding,
mapping with checkpoints, replay), calls its ``pump`` from a timer in the
worker's thread, and turns the pipeline's events into Qt signals. The GUI
talks to it only through queued signals (:class:`WorkerCommands`), each
connected to the worker's slot of the same name, and hears back through its
past-tense signals; map updates travel through the pipeline's one-slot
mailbox of :class:`~irmap_gui.pipeline.MapPatch` objects that the GUI's ~45 Hz
timer takes (:meth:`MappingWorker.take_patch`) and applies to its
:class:`~irmap_gui.pipeline.MapMirror`.

The worker stops on a ``threading.Event`` (:meth:`MappingWorker.request_stop`).
"""

from __future__ import annotations

from pathlib import Path

import shiboken6
from PySide6.QtCore import QCoreApplication, QObject, QThread, QTimer, Signal, Slot

from irmap_gui.core.spec import SensorSpec
from irmap_gui.pipeline import REPLAY_SPEEDS, VIRTUAL_ROBOTS, MapMirror, MapPatch, Pipeline
from irmap_gui.store.recorder import (
    Recorder, default_recordings_dir, find_unsaved_recordings, forget_recording_marker,
    new_recording_path,
)

__all__ = ["MapMirror", "MapPatch", "MappingWorker", "REPLAY_SPEEDS", "Recorder", "VIRTUAL_ROBOTS",
           "WorkerCommands", "default_recordings_dir", "find_unsaved_recordings",
           "forget_recording_marker", "new_recording_path"]


class WorkerCommands(QObject):
    """Queued commands from the GUI to the :class:`MappingWorker`.

    Lives in the GUI thread; each signal is connected to the worker's slot of
    the same name (:meth:`MappingWorker.connect_commands`), so emitting it runs
    the slot in the worker's thread.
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
    resume_tour = Signal()            # the virtual robot back onto its world's path
    list_ports = Signal()
    save_session = Signal(object, object)  # Path, Calibration (or its file) or None
    record_event = Signal(str, object)  # host event name, fields (into the recording)
    open_session = Signal(object)     # Path
    shutdown = Signal()


class MappingWorker(QObject):
    """Acquisition and mapping in one thread (see the module docstring).

    The parameters are the :class:`~irmap_gui.pipeline.Pipeline`'s (settings,
    corrector, spec (required, keyword), recordings_dir, start_virtual, virtual_speed,
    port_lister, link_factory, checkpoint_interval, publish_hz, slice_s,
    rest_ms, reconnect_interval_s).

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
        ``problems``, ``live``; for a log file also ``settings`` (the
        MapperSettings it maps with: a log that names its scanner brings that
        scanner's R_max) and ``sensor`` (the SensorSpec it maps with).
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
    sensor_in_use(object, object)
        A live link came up: the ``SensorSpec`` and ``MapperSettings`` it
        maps with (a URG's profile, or the app's own for the robot).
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
    sensor_in_use = Signal(object, object)
    finished = Signal()

    def __init__(self, settings=None, corrector=None, *, spec: SensorSpec,
                 recordings_dir: Path | None = None, **pipeline_kw):
        super().__init__()
        # the pipeline's events by name, each to the signal of that name
        self._signals = {
            "connected": self.connected,
            "disconnected": self.disconnected,
            "reconnecting": self.reconnecting,
            "identity_received": self.identity_received,
            "scan_mapped": self.scan_mapped,
            "log_opened": self.log_opened,
            "replay_position_changed": self.replay_position_changed,
            "playing_changed": self.playing_changed,
            "replay_finished": self.replay_finished,
            "job_progress": self.job_progress,
            "recording_changed": self.recording_changed,
            "stats_updated": self.stats_updated,
            "ports_listed": self.ports_listed,
            "error_occurred": self.error_occurred,
            "message_logged": self.message_logged,
            "drive_state_changed": self.drive_state_changed,
            "session_saved": self.session_saved,
            "session_loaded": self.session_loaded,
            "scan_received": self.scan_received,
            "sensor_in_use": self.sensor_in_use,
        }
        self.pipeline = Pipeline(settings, corrector, spec=spec,
                                 recordings_dir=recordings_dir or default_recordings_dir(),
                                 on_event=self._relay, **pipeline_kw)
        self._timer: QTimer | None = None
        self._shut_down = False

    def _relay(self, name: str, *args) -> None:
        self._signals[name].emit(*args)

    # -- what the GUI reads ------------------------------------------------
    @property
    def stop_event(self):
        return self.pipeline.stop_event

    @property
    def settings(self):
        return self.pipeline.settings

    @property
    def corrector(self):
        return self.pipeline.corrector

    @property
    def mapper(self):
        """The mapper (worker thread only; tests read it after the thread ended)."""
        return self.pipeline.mapper

    @property
    def identity(self) -> dict | None:
        return self.pipeline.identity

    def trajectory(self):
        return self.pipeline.trajectory()

    def take_patch(self) -> MapPatch | None:
        """The newest map patch, or None; called from the GUI thread.

        The patch covers every change since the previous call.
        """
        return self.pipeline.take_patch()

    # -- lifecycle -----------------------------------------------------------
    @Slot()
    def start(self) -> None:
        """Start the worker's timer (call in the worker's thread)."""
        self._timer = QTimer(self)
        self._timer.setInterval(10)
        self._timer.timeout.connect(self._on_timer)
        self._timer.start()

    def connect_commands(self, commands: WorkerCommands) -> None:
        """Connect each command signal to the slot of the same name."""
        c = commands
        c.open_port.connect(self.open_port)
        c.close_port.connect(self.close_port)
        c.set_auto_reconnect.connect(self.set_auto_reconnect)
        c.set_record_on_connect.connect(self.set_record_on_connect)
        c.start_recording.connect(self.start_recording)
        c.stop_recording.connect(self.stop_recording)
        c.set_recordings_dir.connect(self.set_recordings_dir)
        c.open_log.connect(self.open_log)
        c.play.connect(self.play)
        c.step.connect(self.step)
        c.seek.connect(self.seek)
        c.set_speed.connect(self.set_speed)
        c.set_loop.connect(self.set_loop)
        c.apply_settings.connect(self.apply_settings)
        c.drive.connect(self.drive)
        c.halt.connect(self.halt)
        c.resume_tour.connect(self.resume_tour)
        c.list_ports.connect(self.list_ports)
        c.save_session.connect(self.save_session)
        c.record_event.connect(self.record_event)
        c.open_session.connect(self.open_session)
        c.shutdown.connect(self.shutdown)

    def request_stop(self) -> None:
        """Ask the worker to stop; safe from any thread (sets the stop event)."""
        self.pipeline.stop_event.set()

    def _on_timer(self) -> None:
        if self.pipeline.stop_event.is_set():
            self._shutdown_now()
            return
        rest_ms = self.pipeline.pump()
        if self._timer is not None:
            self._timer.setInterval(rest_ms)

    @Slot()
    def shutdown(self) -> None:
        self.pipeline.stop_event.set()
        self._shutdown_now()

    def _shutdown_now(self) -> None:
        if self._shut_down:
            return
        self._shut_down = True
        timer, self._timer = self._timer, None
        if timer is not None:
            timer.stop()
            shiboken6.delete(timer)  # here, in its own thread
        self.pipeline.close()
        thread = QThread.currentThread()
        app = QCoreApplication.instance()
        if app is not None and thread is self.thread() and thread is not app.thread():
            # hand the object back so that it can be deleted from the GUI thread
            self.moveToThread(app.thread())
        self.finished.emit()
        if thread is not None and app is not None and thread is not app.thread():
            thread.quit()

    # -- commands (slots: queued from the GUI thread) -----------------------------
    @Slot(object)
    def open_port(self, port_spec: dict) -> None:
        self.pipeline.open_port(port_spec)

    @Slot()
    def close_port(self) -> None:
        self.pipeline.close_port()

    @Slot(bool)
    def set_auto_reconnect(self, on: bool) -> None:
        self.pipeline.set_auto_reconnect(on)

    @Slot(bool)
    def set_record_on_connect(self, on: bool) -> None:
        self.pipeline.set_record_on_connect(on)

    @Slot(object)
    def start_recording(self, path) -> None:
        self.pipeline.start_recording(path)

    @Slot()
    def stop_recording(self) -> None:
        self.pipeline.stop_recording()

    @Slot(object)
    def set_recordings_dir(self, path) -> None:
        self.pipeline.set_recordings_dir(path)

    @Slot(object)
    def open_log(self, path) -> None:
        self.pipeline.open_log(path)

    @Slot(bool)
    def play(self, on: bool) -> None:
        self.pipeline.play(on)

    @Slot(int)
    def step(self, delta: int) -> None:
        self.pipeline.step(delta)

    @Slot(int)
    def seek(self, index: int) -> None:
        self.pipeline.seek(index)

    @Slot(object)
    def set_speed(self, speed) -> None:
        self.pipeline.set_speed(speed)

    @Slot(bool)
    def set_loop(self, on: bool) -> None:
        self.pipeline.set_loop(on)

    @Slot(object, object, object)
    def apply_settings(self, settings, corrector, spec) -> None:
        self.pipeline.apply_settings(settings, corrector, spec)

    @Slot(float, float)
    def drive(self, v_cm_s: float, omega_rad_s: float) -> None:
        self.pipeline.drive(v_cm_s, omega_rad_s)

    @Slot()
    def halt(self) -> None:
        self.pipeline.halt()

    @Slot()
    def resume_tour(self) -> None:
        self.pipeline.resume_tour()

    @Slot()
    def list_ports(self) -> None:
        self.pipeline.list_ports()

    @Slot(object, object)
    def save_session(self, path, calibration) -> None:
        self.pipeline.save_session(path, calibration)

    @Slot(str, object)
    def record_event(self, name: str, fields) -> None:
        self.pipeline.record_event(name, fields)

    @Slot(object)
    def open_session(self, path) -> None:
        self.pipeline.open_session(path)
