"""The link page: which scanner (the connected robot, the virtual rig, or a recorded run)."""

from __future__ import annotations

import threading
from pathlib import Path

from PySide6.QtCore import Signal, Slot
from PySide6.QtWidgets import (
    QButtonGroup, QHBoxLayout, QLabel, QLineEdit, QPushButton, QRadioButton, QSpinBox, QVBoxLayout,
    QWizardPage,
)

from irmap_gui.device import range_error
from irmap_gui.errors import UserError
from irmap_gui.ui.calibration_panels import message_box, show_message
from irmap_gui.ui.calibration_wizard.common import sentence

class LinkPage(QWizardPage):
    """Signals: ``log_loaded(str path, object LoggedRun or None, str problem)``."""

    log_loaded = Signal(str, object, str)

    def __init__(self, wizard):
        super().__init__()
        self.wiz = wizard
        self.setTitle("Which scanner?")
        self.setSubTitle("Calibrate the robot you are connected to, try the procedure on the "
                         "virtual calibration rig, or fit and train a recorded run again.")
        self.live = QRadioButton()
        self.live.setObjectName("source_live")
        self.rig = QRadioButton("The virtual calibration rig")
        self.rig.setObjectName("source_rig")
        group = QButtonGroup(self)
        self.recorded = QRadioButton("A recorded calibration run (.irlog), to fit and train again")
        self.recorded.setObjectName("source_recording")
        group.addButton(self.live)
        group.addButton(self.rig)
        group.addButton(self.recorded)
        if wizard.link is not None:
            self.live.setText(f"The connected robot: {wizard.link.description}")
            self.live.setChecked(True)
            if wizard.link.log_path:
                live_note = ("You place the plate yourself at each station. The readings and "
                             "the stations' true distances go into the main recording, "
                             f"{wizard.link.log_path}.")
            else:
                live_note = ("You place the plate yourself at each station. <b>The main window "
                             "is not recording</b>: to be able to redo this calibration offline "
                             "from its log, start recording (Device → Record, Ctrl+R) before you go on.")
        else:
            self.live.setText("The connected robot")
            self.live.setEnabled(False)
            (self.rig if wizard.rig_available else self.recorded).setChecked(True)
            live_note = ("No robot is connected. To calibrate a real scanner, close this wizard, "
                         "connect the robot from the main window, and open Tools → Calibrate… "
                         "again.")
        self.live_note = QLabel(live_note)
        self.live_note.setWordWrap(True)
        self.live_note.setContentsMargins(24, 0, 0, 8)
        rig_note = QLabel(f"A simulated {wizard.spec.model} facing a plate, with "
                          f"{range_error.describe(wizard.spec)}. The wizard moves the plate itself "
                          "and can run every station unattended, faster than real time. The run "
                          "is recorded as a log like any other.")
        rig_note.setObjectName("rig_note")
        self.rig.setEnabled(wizard.rig_available)
        rig_note.setWordWrap(True)
        rig_note.setContentsMargins(24, 0, 0, 0)
        self.seed = QSpinBox()
        self.seed.setObjectName("rig_seed")
        self.seed.setRange(0, 2**31 - 1)
        self.seed.setValue(wizard.rig_seed)
        seed_row = QHBoxLayout()
        seed_row.setContentsMargins(24, 0, 0, 0)
        seed_row.addWidget(QLabel("Noise seed:"))
        seed_row.addWidget(self.seed)
        seed_row.addStretch(1)
        self.seed.setEnabled(self.rig.isChecked())
        self.rig.toggled.connect(self.seed.setEnabled)
        self.warning = message_box("warning")
        layout = QVBoxLayout(self)
        layout.addWidget(self.live)
        layout.addWidget(self.live_note)
        layout.addWidget(self.rig)
        layout.addWidget(rig_note)
        layout.addLayout(seed_row)
        layout.addWidget(self.recorded)
        self.log_path = QLineEdit()
        self.log_path.setObjectName("recording_path")
        self.log_path.setPlaceholderText("a log recorded by this wizard or during a calibration")
        choose = QPushButton("Choose…")
        choose.setObjectName("choose_recording")
        choose.clicked.connect(self._choose_log)
        log_row = QHBoxLayout()
        log_row.setContentsMargins(24, 0, 0, 0)
        log_row.addWidget(self.log_path, 1)
        log_row.addWidget(choose)
        layout.addLayout(log_row)
        for w in (self.log_path, choose):
            w.setEnabled(self.recorded.isChecked())
            self.recorded.toggled.connect(w.setEnabled)
        self.log_path.textChanged.connect(self._forget_loaded)
        self.loading = QLabel()
        self.loading.setObjectName("loading")
        self.error = message_box("error")
        self.error.setObjectName("recording_error")
        layout.addWidget(self.loading)
        layout.addWidget(self.error)
        layout.addSpacing(12)
        layout.addWidget(self.warning)
        layout.addStretch(1)
        self._loading = False
        self._loaded = None  # (path, LoggedRun) once read
        self.log_loaded.connect(self._on_log_loaded)

    def initializePage(self):
        if self.wiz.run is not None and self.wiz.run.accepted:
            show_message(self.warning, "Changing the scanner here starts a new run: the stations "
                                       "collected so far are discarded.")

    def validatePage(self) -> bool:
        self.wiz.use_rig = self.rig.isChecked()
        self.wiz.rig_seed = int(self.seed.value())
        if not self.recorded.isChecked():
            self.wiz.offline = None
            return True
        # a recording is read in a worker thread; Next goes on when it is in
        if self._loaded is not None:
            self.wiz.use_recording(*self._loaded)
            return True
        if self._loading:
            return False
        text = self.log_path.text().strip()
        if not text:
            show_message(self.error, "Choose the recording of a calibration run.")
            return False
        path = Path(text).expanduser()
        self._loading = True
        show_message(self.error, None)
        self.loading.setText(f"Reading {path}…")

        def read():
            from irmap_gui.core.calibration import stations_from_replay
            from irmap_gui.store.replay import Replay

            try:
                run = stations_from_replay(Replay(path))
            except (OSError, UserError, ValueError) as exc:
                self.log_loaded.emit(str(path), None, str(exc))
                return
            self.log_loaded.emit(str(path), run, "")

        threading.Thread(target=read, name="irmap-read-calibration-log", daemon=True).start()
        return False

    def nextId(self) -> int:
        # a recording has its stations already: straight to the results
        if self.recorded.isChecked():
            return self.wiz.pageIds()[self.wiz.PAGE_RESULTS]
        return super().nextId()

    @Slot(str, object, str)
    def _on_log_loaded(self, path: str, run, problem: str) -> None:
        self._loading = False
        self.loading.setText("")
        if run is None:
            show_message(self.error, sentence(problem) + " Choose another recording.")
            return
        if self.log_path.text().strip() and Path(self.log_path.text().strip()).expanduser() != Path(path):
            return  # the user chose another file meanwhile
        self._loaded = (path, run)
        if self.wiz.currentPage() is self:
            self.wiz.next()

    def _forget_loaded(self, *_):
        self._loaded = None

    def _choose_log(self) -> None:
        chosen = self.wiz.choose_log_path(self, self.log_path.text())
        if chosen:
            self.log_path.setText(str(chosen))
