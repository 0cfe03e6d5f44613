"""The main window's files: logs, sessions, export, recent files, drops, recovery, dialogs.

A part of :class:`~irmap_gui.ui.main_window.MainWindow`, which it is mixed into:
it uses the window's widgets, worker commands and state.
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QFileDialog, QMessageBox

from irmap_gui.store.readers import LOG_SUFFIXES
from irmap_gui.store.recorder import find_unsaved_recordings, forget_recording_marker

LOG_FILTER = ("Logs (*.irlog *.log *.gz *.clf *.mcap *.db3);;irmap logs (*.irlog);;"
              "CARMEN logs (*.log *.gz *.clf);;ROS 2 bags (*.db3 *.mcap);;All files (*)")
#: What a drop opens: a session, a log of any format (told by its content), a bag folder.
DROP_SUFFIXES = (".irmap", *LOG_SUFFIXES)


def _droppable(path: str) -> bool:
    return path.lower().endswith(DROP_SUFFIXES) or (Path(path) / "metadata.yaml").is_file()
SESSION_FILTER = "irmap sessions (*.irmap);;All files (*)"


class FilesMixin:
    """The main window's files: logs, sessions, export, recent files, drops, recovery, dialogs."""

    def choose_recordings_dir(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Recordings folder", str(self.recordings_dir))
        if folder:
            self.recordings_dir = Path(folder)
            self.commands.set_recordings_dir.emit(self.recordings_dir)
            self.report("info", f"New recordings go to {folder}")

    def offer_recovery(self) -> None:
        """Offer back recordings that a crash left open."""
        found = find_unsaved_recordings(self.recordings_dir)
        if not found:
            return
        info = found[0]
        if self._choose_recovery is not None:
            action = self._choose_recovery(found)
        else:
            box = QMessageBox(self)
            box.setIcon(QMessageBox.Icon.Question)
            box.setWindowTitle("Recover recording")
            box.setText(f"irmap did not close the recording {info['path'].name} "
                        f"(started {info['started'] or 'earlier'}, {info['size'] / 1024:.0f} kB).")
            box.setInformativeText("Everything received up to the crash is in it. Open it for replay?")
            open_b = box.addButton("Open", QMessageBox.ButtonRole.AcceptRole)
            box.addButton("Keep for Later", QMessageBox.ButtonRole.RejectRole)
            discard_b = box.addButton("Discard", QMessageBox.ButtonRole.DestructiveRole)
            box.setDefaultButton(open_b)
            box.exec()
            clicked = box.clickedButton()
            action = ("open" if clicked is open_b else "discard" if clicked is discard_b else "keep", info)
        if not action:
            return
        what, info = action
        if what == "discard":
            Path(info["path"]).unlink(missing_ok=True)
            forget_recording_marker(info)
            self.report("info", f"Discarded the recording {info['path']}")
            return
        forget_recording_marker(info)
        self.store.add_recent_file(info["path"])
        self.report("info", f"Recovered the recording {info['path']}")
        if what == "open":
            self.open_log(info["path"])

    def open_log_dialog(self) -> None:
        path = self._dialog_open("Open log", self.store.last_folder(), LOG_FILTER)
        if path:
            self.open_log(path)

    def open_log(self, path, play: bool = False) -> None:
        """Open a log for replay (asks first while connected or recording)."""
        path = Path(path)
        if self._link_state != "disconnected" or self._recording:
            if not self._ask("Open log", "This ends the connection and the recording in progress. "
                                         "Open the log anyway?"):
                return
        if not path.exists():
            self.report("error", f"{path}: no such file")
            return
        self.store.set_last_folder(path.parent)
        self.store.add_recent_file(path)
        self._log_path = str(path)
        self._session_path = ""
        self._clear_views()
        self._load_truth_for(path)
        self.commands.open_log.emit(path)
        if play:
            self.commands.play.emit(True)

    def _fill_recent_menu(self) -> None:
        m = self.recent_menu
        m.clear()
        files = self.store.recent_files()
        for p in files:
            a = m.addAction(Path(p).name)
            a.setToolTip(p)
            a.setStatusTip(p)
            a.triggered.connect(lambda _=False, p=p: self._open_any(p))
        if not files:
            a = m.addAction("(none)")
            a.setEnabled(False)
        m.addSeparator()
        m.addAction("Clear List", self.store.clear_recent_files)

    def _open_any(self, path) -> None:
        if str(path).endswith(".irmap"):
            self.open_session(path)
        else:
            self.open_log(path)

    # -- drag and drop -------------------------------------------------------

    def dragEnterEvent(self, event):
        urls = event.mimeData().urls() if event.mimeData().hasUrls() else []
        if any(u.isLocalFile() and _droppable(u.toLocalFile()) for u in urls):
            event.acceptProposedAction()
        else:
            event.ignore()

    def dropEvent(self, event):
        for u in event.mimeData().urls():
            if u.isLocalFile() and _droppable(u.toLocalFile()):
                event.acceptProposedAction()
                self._open_any(u.toLocalFile())
                return
        event.ignore()

    def save_session(self, ask: bool = False) -> None:
        path = self._session_path
        if ask or not path:
            default = self._session_path or str(Path(self.store.last_folder()) / "map.irmap")
            path = self._dialog_save("Save session", default, SESSION_FILTER)
            if not path:
                return
            if not path.endswith(".irmap"):
                path += ".irmap"
        self.statusBar().showMessage(f"Saving {path}…")
        self.commands.save_session.emit(Path(path), self.settings_panel.calibration)

    def _on_session_saved(self, path: str) -> None:
        self._session_path = path
        self.store.add_recent_file(path)
        self.store.set_last_folder(Path(path).parent)
        self.report("info", f"Session saved: {path}")
        self.statusBar().showMessage(f"Saved {path}", 4000)

    def open_session_dialog(self) -> None:
        path = self._dialog_open("Open session", self.store.last_folder(), SESSION_FILTER)
        if path:
            self.open_session(path)

    def open_session(self, path) -> None:
        if self._link_state != "disconnected" or self._recording:
            if not self._ask("Open session", "This ends the connection and the recording in progress. "
                                             "Open the session anyway?"):
                return
        self.store.add_recent_file(path)
        self.store.set_last_folder(Path(path).parent)
        self._clear_views()
        self._load_truth_for(None)
        self.commands.open_session.emit(Path(path))

    def _on_session_loaded(self, info: dict) -> None:
        self._session_path = info.get("path", "")
        settings = info.get("settings")
        if settings is not None:
            self.settings_panel.set_settings(settings, emit=False)
        self.settings_panel.set_calibration(info.get("calibration"), "from the session")
        if info.get("warning"):  # said in the messages already (message_logged)
            self.report("info", f"Opened session {self._session_path}: its map as saved, nothing to replay")
        else:
            self.report("info", f"Opened session {self._session_path}")

    def export_dialog(self) -> None:
        snap = self.mirror.frozen()
        if snap is None:
            self.report("warning", "Nothing to export yet: open a log or connect first")
            return
        from irmap_gui.ui.export_dialog import ExportDialog

        log = self._log_path or self._recording_path or None
        try:
            dlg = ExportDialog(self, snapshot=snap, log_path=log, settings=self.worker.settings,
                               calibration=self.settings_panel.calibration_path or None)
        except (TypeError, ValueError) as exc:
            self.report("error", f"could not prepare the export: {exc}")
            return
        dlg.export_finished.connect(self._on_export_finished)
        dlg.export_failed.connect(self._on_export_failed)
        dlg.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        dlg.open()
        self.export_window = dlg

    def _on_export_finished(self, paths: list) -> None:
        self.report("info", "Exported: " + ", ".join(paths))

    def _on_export_failed(self, message: str) -> None:
        self.report("error", f"Export failed: {message}")

    def _dialog_open(self, caption, folder, filt) -> str:
        if self._dialogs is not None:
            return self._dialogs.open_file(caption, folder, filt) or ""
        return QFileDialog.getOpenFileName(self, caption, folder, filt)[0]

    def _dialog_open_adapter(self, parent, caption, folder, filt) -> str:
        return self._dialog_open(caption, folder or self.store.last_folder(), filt)

    def _dialog_save(self, caption, default, filt) -> str:
        if self._dialogs is not None:
            return self._dialogs.save_file(caption, default, filt) or ""
        return QFileDialog.getSaveFileName(self, caption, default, filt)[0]
