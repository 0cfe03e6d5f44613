"""The main window's calibration: the wizard, calibration files and the viewer.

A part of :class:`~irmap_gui.ui.main_window.MainWindow`, which it is mixed into:
it uses the window's widgets, worker commands and state.
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import Qt

from irmap_gui.errors import UserError

CALIBRATION_FILTER = "Calibration (*.json);;All files (*)"


class CalibrationMixin:
    """The main window's calibration: the wizard, calibration files and the viewer."""

    def open_calibration_wizard(self) -> None:
        from irmap_gui.ui.calibration_sources import LinkSource
        from irmap_gui.ui.calibration_wizard import CalibrationWizard

        link = None
        if self._link_state == "connected":
            link = LinkSource(self.worker.scan_received, self._record_event,
                              port=self.connection_panel.port_combo.currentText(),
                              log_path=self._recording_path if self._recording else None)
        spec = self.settings_panel.spec()
        mapped = getattr(self.worker.pipeline, "spec", None)
        if mapped is not None and mapped.name != spec.name:
            spec = mapped  # a URG connected, or a log of another scanner: that scanner's plan
        wiz = CalibrationWizard(self, link=link, settings=self.store,
                                previous=self.settings_panel.calibration,
                                recordings_dir=self.recordings_dir, spec=spec)
        self._calibration_link = link
        wiz.calibration_saved.connect(self._on_calibration_saved)
        wiz.calibration_applied.connect(self._on_calibration_applied)
        wiz.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        wiz.open()
        self.calibration_window = wiz

    def _record_event(self, name: str, fields: dict) -> None:
        self.commands.record_event.emit(name, dict(fields))

    def _on_calibration_saved(self, path: str) -> None:
        self._new_calibration_path = path
        self.report("info", f"Calibration saved: {path}")

    def _on_calibration_applied(self, calibration) -> None:
        label = self._new_calibration_path or "new calibration"
        self.settings_panel.set_calibration(calibration, label)
        self.settings_panel.apply_now()
        self.report("info", "Mapping with the new calibration")

    def open_calibration_dialog(self) -> None:
        folder = str(Path(self.settings_panel.calibration_path).parent) \
            if self.settings_panel.calibration_path else self.store.last_folder()
        path = self._dialog_open("Open calibration", folder, CALIBRATION_FILTER)
        if path:
            self.open_calibration(path)

    def open_calibration(self, path):
        """Show a calibration file's figures, with *Apply to the mapper*.

        A file that cannot be read is reported once in Messages and changes
        nothing: the calibration in use stays. Returns the viewer, or None.
        """
        from irmap_gui.ui.calibration_panels import CalibrationViewer

        try:
            viewer = CalibrationViewer.from_file(path, self)
        except (UserError, OSError, ValueError) as exc:
            msg = str(exc) if str(path) in str(exc) else f"{path}: {exc}"
            self.report("error", f"calibration not opened: {msg}")
            return None
        return self._show_calibration_viewer(viewer, str(path))

    def _show_calibration_viewer(self, viewer, path: str):
        from PySide6.QtWidgets import QDialogButtonBox

        viewer.apply_button = None
        buttons = viewer.findChild(QDialogButtonBox)
        apply = QDialogButtonBox.StandardButton.Apply
        if buttons is not None:
            b = buttons.addButton(apply)
            b.setText("Apply to the Mapper")
            b.setToolTip("Map with this calibration's corrector and σ coefficients")
            b.clicked.connect(lambda _=False: self._apply_viewed_calibration(viewer, path))
            viewer.apply_button = b
        viewer.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
        viewer.open()
        self.calibration_viewer = viewer
        return viewer

    def _apply_viewed_calibration(self, viewer, path: str) -> None:
        # the very object shown is applied, not the file read again
        self.settings_panel.set_calibration(viewer.calibration, path)
        self.store.set_calibration_path(path if Path(path).is_file() else "")
        self.settings_panel.apply_now()
        self.report("info", f"Mapping with the calibration {path}")
        viewer.accept()

    def show_calibration_in_use(self) -> None:
        """The figures of the calibration the mapper uses (when it is not the paper's)."""
        from irmap_gui.ui.calibration_panels import CalibrationViewer

        cal = self.settings_panel.calibration
        if cal is None:
            self.report("info", "The mapper uses the paper's network and eq. 1: no calibration "
                                "data to show")
            return
        path = self.settings_panel.calibration_path
        viewer = self._show_calibration_viewer(CalibrationViewer(cal, self, path=path or None), path)
        if viewer.apply_button is not None:
            viewer.apply_button.setVisible(False)  # it is the one in use
