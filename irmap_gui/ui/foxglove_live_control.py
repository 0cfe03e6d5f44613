"""View → Serve to Foxglove: the live map on a local Foxglove WebSocket (off by default).

:class:`LiveFoxgloveControl` owns a :class:`~irmap_gui.store.foxglove_live.LiveFoxglove`
server and a checkable :class:`QAction` that starts and stops it. Hand it the
newest snapshot from the window's redraw timer with :meth:`push`: with no
client connected nothing is encoded, and the map is sent at most twice a
second (about 0.4 ms to encode a 351 x 351 grid), so the GUI thread is not
held up. Wiring, in the main window::

    self.foxglove = LiveFoxgloveControl(self)
    view_menu.addAction(self.foxglove.action)
    self.foxglove.status_changed.connect(lambda text: self.report("info", text))
    # in the ~30 Hz redraw: self.foxglove.push(self.mirror.snapshot)
    # on close: self.foxglove.stop()
"""

from __future__ import annotations

from PySide6.QtCore import QObject, Signal, Slot
from PySide6.QtGui import QAction

from irmap_gui.store.foxglove_live import DEFAULT_PORT, LiveFoxglove


class LiveFoxgloveControl(QObject):
    """A checkable action serving the live session to Foxglove on localhost.

    Parameters
    ----------
    parent : QObject, optional
    port : int
        TCP port on 127.0.0.1 (0 = any free port).

    Signals
    -------
    status_changed(str)
        A line for the status bar: the URL to open, or why it stopped.
    failed(str)
        The server could not start (port in use); the action is unchecked.
    """

    status_changed = Signal(str)
    failed = Signal(str)

    def __init__(self, parent: QObject | None = None, port: int = DEFAULT_PORT):
        super().__init__(parent)
        self.server = LiveFoxglove(port=port)
        self.action = QAction("Serve to &Foxglove", self)
        self.action.setCheckable(True)
        self.action.setChecked(False)
        self.action.setToolTip(f"Serve the live map on ws://127.0.0.1:{port} for Foxglove "
                               "(Open connection → Foxglove WebSocket)")
        self.action.toggled.connect(self.set_enabled)

    @property
    def running(self) -> bool:
        return self.server.running

    @Slot(bool)
    def set_enabled(self, on: bool) -> None:
        if on and not self.server.running:
            try:
                self.server.start()
            except OSError as exc:
                self.action.blockSignals(True)
                self.action.setChecked(False)
                self.action.blockSignals(False)
                self.failed.emit(str(exc))
                self.status_changed.emit(f"Foxglove server not started: {exc}")
                return
            self.status_changed.emit(f"Serving the live map to Foxglove on {self.server.url}")
        elif not on and self.server.running:
            self.server.stop()
            self.status_changed.emit("Foxglove server stopped")
        if self.action.isChecked() != self.server.running:
            self.action.blockSignals(True)
            self.action.setChecked(self.server.running)
            self.action.blockSignals(False)

    def push(self, snapshot) -> bool:
        """Publish the newest snapshot if the server runs; True if anything was sent."""
        if not self.server.running or snapshot is None:
            return False
        return self.server.publish(snapshot)

    def stop(self) -> None:
        self.set_enabled(False)
