"""The main window: map in the middle, docks around it, the worker behind it.

:class:`MainWindow` gets its collaborators passed in (a worker factory, the
settings store, the recordings folder, dialogs), so a test builds one with a
virtual device and no patching; :mod:`irmap_gui.ui.app` assembles the real
ones. The window never waits on I/O or long computation: it sends commands to
the :class:`~irmap_gui.ui.worker.MappingWorker` as queued signals and pulls
the newest map patch on a ~45 Hz timer.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from PySide6.QtCore import QEvent, QSignalBlocker, Qt, QThread, QTimer, Signal
from PySide6.QtWidgets import (
    QAbstractSpinBox, QApplication, QComboBox, QDockWidget, QFrame, QLineEdit, QMainWindow,
    QMessageBox, QPlainTextEdit, QScrollArea, QStyle, QTextEdit, QVBoxLayout, QWidget,
)

from irmap_gui.store.foxglove_live import DEFAULT_PORT as FOXGLOVE_PORT
from irmap_gui.ui.connection_panel import ConnectionPanel
from irmap_gui.ui.drive_pad import DrivePad
from irmap_gui.ui.foxglove_live_control import LiveFoxgloveControl
from irmap_gui.ui.frame_gate import FrameGateMixin
from irmap_gui.ui.main_actions import ActionsMixin
from irmap_gui.ui.main_calibration import CalibrationMixin
from irmap_gui.ui.main_files import FilesMixin
from irmap_gui.ui.main_foxglove import FoxgloveMixin, NewestOnly
from irmap_gui.ui.main_startup import StartupMixin
from irmap_gui.ui.main_status import StatusMixin
from irmap_gui.ui.main_tour import TourMixin
from irmap_gui.ui.main_truth import TruthMixin
from irmap_gui.ui.process import require_process_setup
from irmap_gui.ui.replay_controls import ReplayControls, format_time
from irmap_gui.ui.settings_dock import SettingsPanel, settings_from_dict, settings_to_dict
from irmap_gui.ui.settings_store import SettingsStore
from irmap_gui.ui.status import LinkHealth, MessageLog
from irmap_gui.ui.views import MapViewLike, ScanViewLike, check_view
from irmap_gui.store.recorder import default_recordings_dir
from irmap_gui.ui.worker import MapMirror, MappingWorker, WorkerCommands


def _make_map_view(parent):
    from irmap_gui.ui.map_view import MapView

    return MapView(parent)


def _make_scan_view(parent):
    from irmap_gui.ui.scan_view import ScanView

    return ScanView(parent)


class MainWindow(ActionsMixin, StatusMixin, FilesMixin, CalibrationMixin, TruthMixin, FoxgloveMixin,
                 TourMixin, StartupMixin, FrameGateMixin, QMainWindow):
    """irmap's main window.

    Parameters
    ----------
    worker_factory : callable (settings, corrector, spec, recordings_dir) -> MappingWorker, or None
        Builds the worker (moved to its own thread here).
    settings_store : SettingsStore or None
    recordings_dir : Path or None
        Where recordings go and where crash recovery looks.
    confirm : callable (title, text) -> bool, or None
        Asks a yes/no question (a message box by default).
    choose_recovery : callable (list of dict) -> (action, dict) or None
        What to do with a recording left by a crash: ``("open" | "keep" |
        "discard", info)``; a message box by default.
    file_dialogs : object or None
        With ``open_file(caption, folder, filter) -> str`` and
        ``save_file(caption, folder, filter) -> str``; Qt's dialogs by default.
    map_view_factory, scan_view_factory : callable (parent) -> QWidget, or None
    redraw_hz : float
        Rate of the timer that pulls map patches: above the 35 frames/s the
        display is meant to reach, since a tick finds no new patch now and then.
    check_recovery : bool
        Look for recordings left by a crash after start-up.
    foxglove_port : int
        Port of File ▸ Serve to Foxglove on 127.0.0.1 (0 = any free port).

    Signals
    -------
    snapshot_drawn(object)
        A map snapshot was handed to the map view (for tests and tools).
    """

    snapshot_drawn = Signal(object)
    #: (key, GroundTruth or None, its name or the error) from the loader thread
    _truth_loaded = Signal(str, object, str)

    def __init__(self, worker_factory=None, *, settings_store: SettingsStore | None = None,
                 recordings_dir: Path | None = None, confirm=None, choose_recovery=None,
                 file_dialogs=None, map_view_factory=None, scan_view_factory=None,
                 redraw_hz: float = 45.0, check_recovery: bool = True,
                 foxglove_port: int = FOXGLOVE_PORT):
        super().__init__()
        require_process_setup("the main window")  # before the worker starts: see ui/process.py
        self.setWindowTitle("irmap")
        self.setObjectName("irmap-main-window")
        self.setAcceptDrops(True)
        self.store = settings_store if settings_store is not None else SettingsStore()
        self.recordings_dir = Path(recordings_dir) if recordings_dir else default_recordings_dir()
        self._confirm = confirm
        self._choose_recovery = choose_recovery
        self._dialogs = file_dialogs
        self._mode = "idle"
        self._link_state = "disconnected"
        self._recording_path = ""
        self._recording = False
        self._log_path = ""
        self._session_path = ""
        self._n_scans = 0
        self._closing = False
        self._shut_down = False
        self._last_scan_version = None
        self._last_scan_drawn = 0.0
        self._scan_pending = None
        self._truth_key = None
        #: the ground truth offered to the map view (occupied, cell_cm, x0_cm, y0_cm), or None
        self.truth = None
        self._auto_fit = True
        self._last_auto_fit = 0.0
        self._fitting = False
        self._retry_pending = False
        self._docks_sized = False
        self._frames = 0
        self._fps_t0 = time.perf_counter()
        self.display_fps = 0.0
        self.mirror = MapMirror()
        self.snapshot = None
        #: the calibration wizard's view of the link (told when the link is lost)
        self._calibration_link = None
        self._new_calibration_path = ""

        # -- views and panels ------------------------------------------------
        self.map_view: MapViewLike = check_view((map_view_factory or _make_map_view)(self),
                                                MapViewLike, "map view")
        self.scan_view: ScanViewLike = check_view((scan_view_factory or _make_scan_view)(self),
                                                  ScanViewLike, "scan view")
        self.replay_controls = ReplayControls()
        self.connection_panel = ConnectionPanel()
        self.drive_pad = DrivePad()
        saved = settings_from_dict(self.store.mapper_settings())
        self.settings_panel = SettingsPanel(settings=saved, file_dialog=self._dialog_open_adapter)
        self.foxglove = LiveFoxgloveControl(self, port=foxglove_port)
        # the window decides when the server starts and stops, so that the
        # thread publishing to it is stopped first (see _set_foxglove)
        self.foxglove.action.toggled.disconnect(self.foxglove.set_enabled)
        self.foxglove.action.toggled.connect(self._set_foxglove)
        self.foxglove.status_changed.connect(self._on_foxglove_status)
        self.foxglove.failed.connect(self._on_foxglove_failed)
        self._foxglove_feeder: NewestOnly | None = None
        self._truth_loaded.connect(self._on_truth_loaded)
        self.link_health = LinkHealth()
        self.message_log = MessageLog()

        central = QWidget()
        lay = QVBoxLayout(central)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        lay.addWidget(self.map_view, 1)
        lay.addWidget(self.replay_controls)
        self.setCentralWidget(central)

        self.docks: dict[str, QDockWidget] = {}
        self._add_dock("connection", "Connection", self.connection_panel, Qt.DockWidgetArea.LeftDockWidgetArea)
        self._add_dock("drive", "Drive", self.drive_pad, Qt.DockWidgetArea.LeftDockWidgetArea)
        self._add_dock("health", "Link health", self.link_health, Qt.DockWidgetArea.LeftDockWidgetArea,
                       scroll=True)
        self._add_dock("scan", "Scan", self.scan_view, Qt.DockWidgetArea.RightDockWidgetArea)
        self._add_dock("settings", "Mapper settings", self.settings_panel, Qt.DockWidgetArea.RightDockWidgetArea,
                       scroll=True)
        self._add_dock("messages", "Messages", self.message_log, Qt.DockWidgetArea.BottomDockWidgetArea)
        self.tabifyDockWidget(self.docks["drive"], self.docks["health"])
        self.docks["drive"].raise_()
        self.tabifyDockWidget(self.docks["scan"], self.docks["settings"])
        self.docks["scan"].raise_()
        self.setCorner(Qt.Corner.BottomLeftCorner, Qt.DockWidgetArea.LeftDockWidgetArea)
        self.setCorner(Qt.Corner.BottomRightCorner, Qt.DockWidgetArea.RightDockWidgetArea)
        self._default_state = None

        self._build_status_bar()
        self._build_actions()
        self._build_tour()
        self._build_menus_and_toolbar()

        # -- the worker ------------------------------------------------------
        settings, err = self.settings_panel.validated()
        if err:
            settings = None
        factory = worker_factory or (lambda s, c, sp, rd: MappingWorker(s, c, spec=sp, recordings_dir=rd))
        cal = self.store.calibration_path()
        if cal and Path(cal).exists():
            self.settings_panel.load_calibration(cal, emit=False)
        self.worker: MappingWorker = factory(settings, self.settings_panel.corrector,
                                             self.settings_panel.spec(), self.recordings_dir)
        self.commands = WorkerCommands()
        self.worker_thread = QThread()
        self.worker_thread.setObjectName("irmap-mapping")
        self.worker.moveToThread(self.worker_thread)
        self.worker.connect_commands(self.commands)
        self.worker_thread.started.connect(self.worker.start)
        self._connect_worker()
        self._connect_panels()
        self.worker_thread.start()

        conn = self.store.connection()
        self.connection_panel.auto_reconnect_box.setChecked(conn["auto_reconnect"])
        self.connection_panel.record_box.setChecked(conn["record_on_connect"])
        self.commands.set_auto_reconnect.emit(conn["auto_reconnect"])
        self.commands.set_record_on_connect.emit(conn["record_on_connect"])
        self.connection_panel.restore(conn)

        self.redraw_timer = QTimer(self)
        # precise: a coarse timer may fire up to 5 % late, which alone would
        # take the display under 35 frames/s
        self.redraw_timer.setTimerType(Qt.TimerType.PreciseTimer)
        self.redraw_timer.setInterval(max(1, int(1000.0 / redraw_hz)))
        self.redraw_timer.timeout.connect(self._tick)
        self.redraw_timer.start()
        self.port_timer = QTimer(self)
        self.port_timer.setInterval(2000)  # devices come and go: keep the list current
        self.port_timer.timeout.connect(self.commands.list_ports.emit)
        self.port_timer.start()
        self.commands.list_ports.emit()

        QApplication.instance().installEventFilter(self)
        self.resize(1280, 800)
        self._size_docks()
        self._default_state = self.saveState()
        geom, state = self.store.window_geometry(), self.store.window_state()
        if geom is not None:
            self.restoreGeometry(geom)
        # the docks' saved layout is restored once the window is shown: restored
        # before, Qt leaves the tab bars of the layout it replaced on screen
        self._pending_state = state
        self._update_mode("idle")
        if check_recovery:
            QTimer.singleShot(0, self.offer_recovery)

    # ------------------------------------------------------------------
    # construction
    # ------------------------------------------------------------------
    def _add_dock(self, key, title, widget, area, scroll=False):
        dock = QDockWidget(title, self)
        dock.setObjectName(f"dock-{key}")
        if scroll:
            # a form may be taller or wider than the dock on a small screen
            area_widget = QScrollArea()
            area_widget.setWidgetResizable(True)
            area_widget.setFrameShape(QFrame.Shape.NoFrame)
            area_widget.setWidget(widget)
            dock.setWidget(area_widget)
        else:
            dock.setWidget(widget)
        dock.setFeatures(QDockWidget.DockWidgetFeature.DockWidgetMovable
                         | QDockWidget.DockWidgetFeature.DockWidgetClosable
                         | QDockWidget.DockWidgetFeature.DockWidgetFloatable)
        self.addDockWidget(area, dock)
        self.docks[key] = dock
        return dock

    def _size_docks(self):
        H, V = Qt.Orientation.Horizontal, Qt.Orientation.Vertical
        w = self.width()
        self.resizeDocks([self.docks["connection"], self.docks["scan"]],
                         [max(285, int(0.17 * w)), max(365, int(0.21 * w))], H)
        self.resizeDocks([self.docks["connection"], self.docks["drive"]], [265, 400], V)
        self.resizeDocks([self.docks["messages"]], [120], V)


    def _connect_worker(self):
        w = self.worker
        w.connected.connect(self._on_connected)
        w.disconnected.connect(self._on_disconnected)
        w.reconnecting.connect(self._on_reconnecting)
        w.identity_received.connect(self._on_identity)
        w.sensor_in_use.connect(self.settings_panel.show_source)
        w.log_opened.connect(self._on_log_opened)
        w.replay_position_changed.connect(self._on_position)
        w.scan_mapped.connect(self._on_scan_mapped)
        w.playing_changed.connect(self._on_playing)
        w.replay_finished.connect(self._on_replay_finished)
        w.job_progress.connect(self._on_job_progress)
        w.recording_changed.connect(self._on_recording_changed)
        w.stats_updated.connect(self._on_stats)
        w.ports_listed.connect(self.connection_panel.set_ports)
        w.error_occurred.connect(self._on_worker_error)
        w.message_logged.connect(self.report)
        w.drive_state_changed.connect(self.drive_pad.set_active)
        w.session_saved.connect(self._on_session_saved)
        w.session_loaded.connect(self._on_session_loaded)
        w.finished.connect(self.worker_thread.quit)

    def _connect_panels(self):
        c = self.commands
        cp = self.connection_panel
        cp.connect_requested.connect(self._connect_requested)
        cp.disconnect_requested.connect(c.close_port.emit)
        cp.rescan_requested.connect(c.list_ports.emit)
        cp.auto_reconnect_toggled.connect(c.set_auto_reconnect.emit)
        cp.record_on_connect_toggled.connect(c.set_record_on_connect.emit)
        cp.ports_changed.connect(self._on_ports_changed)
        self.drive_pad.drive_requested.connect(c.drive.emit)
        self.drive_pad.stop_requested.connect(c.halt.emit)
        rc = self.replay_controls
        rc.play_toggled.connect(c.play.emit)
        rc.step_requested.connect(self.step)
        rc.seek_requested.connect(self.seek)
        rc.speed_changed.connect(self._on_speed)
        rc.loop_toggled.connect(c.set_loop.emit)
        rc.loop_toggled.connect(self.act_loop.setChecked)
        sp = self.settings_panel
        sp.settings_changed.connect(self._on_settings_changed)
        sp.error_occurred.connect(lambda text: self.report("error", text))
        sp.calibration_loaded.connect(self.store.set_calibration_path)
        sp.figures_requested.connect(self.show_calibration_in_use)
        mv = self.map_view
        mv.follow_changed.connect(self._on_follow_changed)
        # a zoom (wheel) or pan by the user ends the automatic fitting
        mv.view_box.sigRangeChangedManually.connect(self._stop_auto_fit)
        mv.view_box.sigPannedByUser.connect(self._stop_auto_fit)
        mv.layer_changed.connect(self._on_layer_changed)
        mv.hovered.connect(self._on_hovered)
        self._hover_sources = (mv.graphics, mv.graphics.viewport())

    # ------------------------------------------------------------------
    # the redraw timer
    # ------------------------------------------------------------------
    def _tick(self):
        patch = self.worker.take_patch()
        if patch is None and not self._retry_pending and self.replay_controls.playing:
            # nothing yet: look again shortly instead of a whole period later
            # (the worker's slices and our ticks drift against each other)
            self._retry_pending = True
            QTimer.singleShot(5, self._tick_again)
        if patch is not None:
            self._frame_started()  # the worker steps aside until the frame is painted
            snap = self.mirror.apply(patch)
            self.snapshot = snap
            self.map_view.set_snapshot(snap)
            self._maybe_auto_fit(snap)
            if snap.raw_ranges_cm is not None and snap.scan_index != self._last_scan_version:
                self._scan_pending = snap
            if snap.pose is not None:
                p = snap.pose
                self.pose_label.setText(f"Robot  x {p.x_cm:7.1f}  y {p.y_cm:7.1f} cm  "
                                        f"θ {math.degrees(p.theta_rad):6.1f}°")
            self._frames += 1
            self.snapshot_drawn.emit(snap)
        # the scan view at most at the scanner's own rate (one scan per
        # 160 ms): nobody reads 100 scans/s, and the map view needs the time
        # when replaying fast. The newest scan waits for its turn rather than
        # being skipped, so the view ends on the scan the map ends on.
        pending = self._scan_pending
        if pending is not None and time.perf_counter() - self._last_scan_drawn >= 0.15:
            self._draw_scan(pending)
        feeder = self._foxglove_feeder
        if feeder is not None and self.snapshot is not None:
            # The snapshot's grids are views of the mirror, which the next
            # patch updates in place: a map sent while a patch lands mixes two
            # consecutive maps cell by cell, never anything else; copying
            # 32 MB per frame to avoid that would cost the display.
            # every tick, new map or not: a client that subscribes while the
            # replay is paused is sent the map. The feeder's thread does the
            # encoding; here it is one hand-over.
            feeder.put(self.snapshot)
            if feeder.error:
                self.report("error", f"Foxglove: {feeder.error}")
                feeder.error = ""
        now = time.perf_counter()
        if now - self._fps_t0 >= 1.0:
            self.display_fps = self._frames / (now - self._fps_t0)
            self._frames = 0
            self._fps_t0 = now
            self.link_health.set_display_fps(self.display_fps)
            mapper_rate = self.link_health.stats.get("mapper_scans_per_s", 0.0) or 0.0
            self.fps_label.setText(f"{self.display_fps:3.0f} fps · {mapper_rate:4.0f} scans/s")

    def _draw_scan(self, snap) -> None:
        self._scan_pending = None
        self._last_scan_version = snap.scan_index
        self._last_scan_drawn = time.perf_counter()
        settings = self.worker.settings
        # the scanner of what is mapped (a log may describe its own), else the panel's profile
        spec = getattr(self.worker.pipeline, "spec", None) or self.settings_panel.sensor
        r_max = float(settings.r_max_cm) if settings is not None else spec.r_max_cm
        if snap.raw_ranges_cm is not None and len(snap.raw_ranges_cm) != spec.n_beams:
            return  # a scan of the log before: the next snapshot is of this one
        self.scan_view.set_scan(snap.raw_ranges_cm, snap.corrected_ranges_cm,
                                spec.beam_angles_rad + spec.mount.theta_rad, spec.min_range_cm, r_max,
                                correction=settings.correction if settings is not None else "nn")

    def _tick_again(self) -> None:
        # keep looking every few ms until this period has drawn a map or the
        # next regular tick is near: one frame per period whenever one exists
        self._retry_pending = False
        if not self._shut_down and self.redraw_timer.remainingTime() > 6:
            self._tick()

    def _maybe_auto_fit(self, snap) -> None:
        """Keep the whole mapped area in view until the user zooms, pans or follows."""
        if not self._auto_fit or snap.scan_index == 0:
            return
        now = time.perf_counter()
        if now - self._last_auto_fit < 0.5 and snap.scan_index < self._n_scans:
            return
        self._last_auto_fit = now
        self._fitting = True
        try:
            self.map_view.fit()
        finally:
            self._fitting = False

    def _stop_auto_fit(self, *_args) -> None:
        if not self._fitting:
            self._auto_fit = False

    def _start_auto_fit(self) -> None:
        self._auto_fit = True
        self._last_auto_fit = 0.0

    # ------------------------------------------------------------------
    # messages
    # ------------------------------------------------------------------
    def report(self, level: str, text: str) -> None:
        """Show a message once: status bar and message log, no dialog."""
        new = self.message_log.add(level, text)
        if level in ("error", "warning") and new:
            self.statusBar().showMessage(("Error: " if level == "error" else "") + text, 8000)
            if level == "error" and not self.docks["messages"].isVisible():
                self.docks["messages"].show()

    # cross-thread signals must land on methods of a QObject (never lambdas,
    # which PySide6 would call in the worker's thread)
    def _on_worker_error(self, text: str) -> None:
        self.report("error", text)

    def _on_replay_finished(self) -> None:
        self.statusBar().showMessage("Replay finished", 4000)

    def _ask(self, title: str, text: str) -> bool:
        if self._confirm is not None:
            return bool(self._confirm(title, text))
        r = QMessageBox.question(self, title, text,
                                 QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.Cancel,
                                 QMessageBox.StandardButton.Cancel)
        return r == QMessageBox.StandardButton.Yes

    # ------------------------------------------------------------------
    # modes
    # ------------------------------------------------------------------
    def _update_mode(self, mode: str) -> None:
        self._mode = mode
        replay = mode == "replay"
        self.replay_controls.setEnabled(replay and self._n_scans > 0)
        for a in (self.act_play, self.act_step_back, self.act_step_fwd, self.act_start, self.act_end):
            a.setEnabled(replay)
        live = self._link_state in ("connected", "connecting", "reconnecting")
        self.act_record.setEnabled(self._link_state == "connected" or self._recording)
        self.act_connect.setText("Disconnect" if live else "Connect")
        self.act_connect.setIcon(self.style().standardIcon(
            QStyle.StandardPixmap.SP_MediaStop if live else QStyle.StandardPixmap.SP_MediaPlay))
        self.act_stop_robot.setEnabled(self._link_state == "connected")
        self._update_title()

    def _update_title(self) -> None:
        if self._mode == "live":
            what = self.connection_panel.port_combo.currentText() or "live"
        elif self._log_path:
            what = Path(self._log_path).name
        else:
            what = ""
        self.setWindowTitle(f"{what} — irmap" if what else "irmap")

    # ------------------------------------------------------------------
    # connection
    # ------------------------------------------------------------------
    def _connect_requested(self, spec: dict) -> None:
        self.store.set_connection(**self.connection_panel.remembered(spec))
        self._link_state = "connecting"
        # the rig's plate moves, the robot stands: no tour there
        self._tour_world = spec.get("kind") == "virtual" and spec.get("world") != "calibration_rig"
        self._clear_views()
        self._load_truth_for(None)
        if spec.get("kind") == "virtual":
            self._load_world_truth(spec.get("world") or "lecture_room")
        self.commands.open_port.emit(spec)
        self._update_mode("live")

    def connect_demo(self, world: str = "lecture_room") -> None:
        """Connect to a bundled virtual robot (what ``--demo`` does)."""
        self.connection_panel.select_port(f"virtual:{world or 'lecture_room'}")
        self.connection_panel.set_state("connecting")
        self._connect_requested({"kind": "virtual", "world": world or "lecture_room",
                                 "key": f"virtual:{world or 'lecture_room'}"})

    def toggle_connection(self) -> None:
        if self._link_state in ("connected", "connecting", "reconnecting"):
            self.commands.close_port.emit()
        else:
            self.connection_panel.connect_button.click()

    def commands_list_ports(self) -> None:
        self.commands.list_ports.emit()

    def _on_connected(self, label: str) -> None:
        if self._link_state == "connecting":  # not a reconnect: a virtual robot starts its tour
            self._tour_link_changed(self._tour_world)
        self._link_state = "connected"
        self.connection_panel.set_state("connected", label)
        self._set_link_label("connected", label)
        self.report("info", f"Connected to {label}")
        self._update_mode("live")

    def _on_disconnected(self, reason: str, by_user: bool) -> None:
        was = self._link_state
        link, self._calibration_link = self._calibration_link, None
        if link is not None:
            link.failed.emit(f"the connection was lost: {reason}")
        self._link_state = "disconnected"
        self._tour_link_changed(False)
        lost = not by_user
        # the port never opened (the error is in the messages already): no live session was had
        state = "failed" if lost and was == "connecting" else "lost" if lost else "disconnected"
        self.connection_panel.set_state(state, reason if lost else "")
        self._set_link_label(state, reason)
        if lost and was == "connected":
            self.report("warning", f"Disconnected: {reason}")
        self._update_mode("idle" if state == "failed" else self._mode)

    def _on_reconnecting(self, label: str) -> None:
        self._link_state = "reconnecting"
        self.connection_panel.set_state("reconnecting")
        self._set_link_label("reconnecting", label)
        self._update_mode("live")

    def _on_identity(self, identity: dict) -> None:
        self.connection_panel.set_identity(identity)

    def _on_ports_changed(self, appeared: list, gone: list) -> None:
        if not self._ports_seen_once:
            self._ports_seen_once = True
            return
        for p in appeared:
            self.report("info", f"Serial port appeared: {p}")
        for p in gone:
            self.report("info", f"Serial port went away: {p}")

    _ports_seen_once = False


    # ------------------------------------------------------------------
    # recording
    # ------------------------------------------------------------------
    def set_recording(self, on: bool) -> None:
        if on == self._recording:
            return
        if on:
            self.commands.start_recording.emit(None)
        else:
            self.commands.stop_recording.emit()

    def _on_recording_changed(self, on: bool, path: str) -> None:
        self._recording = bool(on)
        if on:
            self._recording_path = path
        with QSignalBlocker(self.act_record):
            self.act_record.setChecked(bool(on))
        self._set_rec_label(on, path)
        if not on and path:
            self.store.add_recent_file(path)
        self._update_mode(self._mode)


    @property
    def recording_path(self) -> str:
        return self._recording_path

    @property
    def recording(self) -> bool:
        return self._recording


    # ------------------------------------------------------------------
    # replay
    # ------------------------------------------------------------------


    def _on_log_opened(self, info: dict) -> None:
        self._n_scans = int(info["n_scans"])
        self.replay_controls.set_log(self._n_scans, info["duration_s"])
        if not info.get("live"):
            self._log_path = info["path"]
            # the dock shows what the log maps with, so applying it keeps the log's R_max
            if info.get("settings") is not None:
                self.settings_panel.set_settings(info["settings"], emit=False)
            if info.get("sensor") is not None:
                self.settings_panel.show_log_sensor(info["sensor"])
            self.report("info", f"Opened {info['path']}: {self._n_scans} scans, "
                                f"{format_time(info['duration_s'])}")
        self._update_mode("replay")

    def _on_scan_mapped(self, scans: int) -> None:
        if self._mode == "live":
            self.replay_controls.position_label.setText(f"live · {scans} scans mapped")

    def _on_position(self, scans: int, t_s: float) -> None:
        self.replay_controls.set_position(scans, t_s)

    def _on_playing(self, on: bool) -> None:
        self.replay_controls.set_playing(on)
        self.act_play.setIcon(self.style().standardIcon(
            QStyle.StandardPixmap.SP_MediaPause if on else QStyle.StandardPixmap.SP_MediaPlay))
        self.act_play.setText("Pause" if on else "Play")

    def toggle_play(self) -> None:
        if self._mode == "replay":
            self.commands.play.emit(not self.replay_controls.playing)

    def step(self, delta: int) -> None:
        if self._mode == "replay":
            self._keep_zoom()
            self.commands.step.emit(int(delta))

    def seek(self, index: int) -> None:
        if self._mode == "replay":
            self._keep_zoom()
            self.commands.seek.emit(int(index))

    def _keep_zoom(self) -> None:
        # a map before and after a seek differ in extent: fitting each would make
        # scrubbing jump; once a map was shown the view stays (F fits, Follow follows)
        if self.snapshot is not None and self.snapshot.scan_index > 0:
            self._auto_fit = False

    def _on_speed(self, speed) -> None:
        self.commands.set_speed.emit(speed)
        for a in self.speed_actions:
            if a.data() == speed:
                a.setChecked(True)


    # ------------------------------------------------------------------
    # settings, sessions, export, calibration
    # ------------------------------------------------------------------
    def _on_settings_changed(self, settings, corrector, spec) -> None:
        self.store.set_mapper_settings(settings_to_dict(settings))
        self.commands.apply_settings.emit(settings, corrector, spec)


    # ------------------------------------------------------------------
    # ground truth beside a log
    # ------------------------------------------------------------------


    # ------------------------------------------------------------------
    def fit_map(self) -> None:
        self._fitting = True
        try:
            self.map_view.fit()
        finally:
            self._fitting = False

    def _set_follow(self, on: bool) -> None:
        if on:
            self._auto_fit = False
        self.map_view.set_follow(on)

    def _on_follow_changed(self, on: bool) -> None:
        if on:
            self._auto_fit = False
        with QSignalBlocker(self.act_follow):
            self.act_follow.setChecked(on)

    def _set_layer(self, name: str) -> None:
        self.map_view.set_layer(name)

    def _on_layer_changed(self, name: str) -> None:
        a = self.layer_actions.get(name)
        if a is not None:
            a.setChecked(True)

    def reset_layout(self) -> None:
        if self._default_state is not None:
            self.restoreState(self._default_state)
        for d in self.docks.values():
            d.show()
        self._size_docks()

    def _clear_views(self) -> None:
        self._last_scan_version = None
        self._scan_pending = None
        self._start_auto_fit()
        self.map_view.clear()
        self.scan_view.clear()


    # ------------------------------------------------------------------
    # keys: drive while connected live
    # ------------------------------------------------------------------
    def eventFilter(self, obj, event) -> bool:
        et = event.type()
        if et in (QEvent.Type.KeyPress, QEvent.Type.KeyRelease) and self.drive_pad.active \
                and isinstance(obj, QWidget) and obj.window() is self:
            focus = QApplication.focusWidget()
            typing = isinstance(focus, (QLineEdit, QAbstractSpinBox, QPlainTextEdit, QTextEdit)) or \
                (isinstance(focus, QComboBox) and focus.isEditable())
            if not typing or event.key() == Qt.Key.Key_Escape:
                if event.isAutoRepeat():
                    return event.key() in _drive_keys()
                if et == QEvent.Type.KeyPress:
                    if self.drive_pad.key_press(event.key()):
                        return True
                elif self.drive_pad.key_release(event.key()):
                    return True
        elif et == QEvent.Type.ApplicationDeactivate and self.drive_pad.held:
            self.drive_pad.stop()  # keys released elsewhere never reach us
        elif et == QEvent.Type.Leave and obj in self._hover_sources:
            self.cursor_label.setText("")  # the mouse left the map: no stale read-out
        return super().eventFilter(obj, event)

    # ------------------------------------------------------------------
    # closing
    # ------------------------------------------------------------------
    def has_unsaved_work(self) -> str:
        """Why closing now would lose something ('' when nothing)."""
        if self._recording:
            return f"A recording is in progress ({Path(self._recording_path).name})."
        if self._link_state in ("connected", "reconnecting"):
            return "The robot is connected."
        return ""

    def closeEvent(self, event):
        if not self._shut_down:
            why = self.has_unsaved_work()
            if why and not self._ask("Quit irmap", f"{why} Stop and quit? The recording stays on disk."):
                event.ignore()
                return
            self._save_window_settings()
            self.shutdown()
        event.accept()

    def showEvent(self, event):
        super().showEvent(event)
        if self._pending_state is not None:
            state, self._pending_state = self._pending_state, None
            self._docks_sized = self.restoreState(state)
        if not self._docks_sized:
            self._docks_sized = True
            QTimer.singleShot(0, self._size_docks)  # once the window has its real size

    def _save_window_settings(self) -> None:
        self.store.save_window(self.saveGeometry(), self.saveState())
        self.store.set_connection(auto_reconnect=self.connection_panel.auto_reconnect_box.isChecked(),
                                  record_on_connect=self.connection_panel.record_box.isChecked())
        s, err = self.settings_panel.validated()
        if s is not None:
            self.store.set_mapper_settings(settings_to_dict(s))
        self.store.sync()

    def shutdown(self, timeout_ms: int = 10000) -> bool:
        """Stop the worker and its thread (the link, the virtual robot, the recording)."""
        if self._shut_down:
            return True
        self._shut_down = True
        self.redraw_timer.stop()
        self.port_timer.stop()
        self._set_foxglove(False)
        self.drive_pad.set_active(False)
        app = QApplication.instance()
        if app is not None:
            app.removeEventFilter(self)
        self.worker.request_stop()
        self.commands.shutdown.emit()
        ok = self.worker_thread.wait(timeout_ms)
        return bool(ok)

    # ------------------------------------------------------------------
    # dialogs
    # ------------------------------------------------------------------


def _drive_keys():
    from irmap_gui.ui.drive_pad import DRIVE_KEYS

    return DRIVE_KEYS


