"""Tools → Calibrate…: the wizard that holds the pages and the run."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from PySide6.QtCore import Signal
from PySide6.QtWidgets import QFileDialog, QWizard

from irmap_gui.core.calibration import Calibration, CalibrationPlan, plan_for_sensor
from irmap_gui.core.calibration_run import CalibrationRun
from irmap_gui.core.spec import PB9_01, SensorSpec
from irmap_gui.errors import UserError
from irmap_gui.ui.calibration_sources import CalibrationSource, RecordedRunSource, VirtualRigSource
from irmap_gui.ui.calibration_wizard.collect import CollectPage
from irmap_gui.ui.calibration_wizard.common import default_calibrations_dir, default_recordings_dir, unique_path
from irmap_gui.ui.calibration_wizard.finish import FinishPage
from irmap_gui.ui.calibration_wizard.intro import IntroPage
from irmap_gui.ui.calibration_wizard.link import LinkPage
from irmap_gui.ui.calibration_wizard.plan import PlanPage
from irmap_gui.ui.calibration_wizard.results import ResultsPage
from irmap_gui.ui.calibration_wizard.training import TrainingPage
from irmap_gui.ui.process import require_process_setup


class CalibrationWizard(QWizard):
    """Tools → Calibrate…: collect stations, show Fig. 3, train, show Fig. 6, save.

    Every collaborator is passed in, so a test builds the wizard with a
    virtual rig and temporary folders and no patching.

    Parameters
    ----------
    parent : QWidget, optional
    link : CalibrationSource, optional
        The live connection (a :class:`~irmap_gui.ui.calibration_sources.LinkSource`);
        None when no robot is connected (the virtual rig is then the only choice).
    rig_factory : callable ``(log_path: Path, seed: int) -> CalibrationSource``, optional
        Builds the virtual rig source; defaults to
        :class:`~irmap_gui.ui.calibration_sources.VirtualRigSource` simulating
        ``spec``'s scanner (any profile).
    settings : SettingsStore, optional
        Where the calibration's path is remembered
        (:meth:`~irmap_gui.ui.settings_store.SettingsStore.set_calibration_path`);
        a new :class:`~irmap_gui.ui.settings_store.SettingsStore` when None
        (it honours ``IRMAP_NO_USER_SETTINGS``).
    previous : Calibration, optional
        The calibration in force now (named on the first page; it stays in
        force unless Finish applies the new one).
    calibrations_dir, recordings_dir : path-like, optional
        Default folder of the saved file, and of the virtual rig's
        recordings.
    choose_save_path : callable ``(parent, suggested: str) -> str or None``, optional
        The "Choose…" file dialog (tests pass a function).
    plan : CalibrationPlan, optional
        The plan the Plan page starts from (by default the profile's,
        :func:`~irmap_gui.core.calibration.plan_for_sensor`: the paper's for
        the PB9-01).
    spec : SensorSpec
        The scanner calibrated: its range, centre beam and name.
    rig_seed, train_seed, train_restarts, train_max_iter : int
        Starting values of the rig's noise seed and the training controls.
    unattended : bool
        Tick "Run all stations unattended" when the virtual rig is used.

    Signals
    -------
    calibration_applied(object)
        Finish with "use it for mapping now": the new :class:`Calibration`;
        the main window gives its corrector and ``sigma_coeffs`` to the mapper.
    calibration_saved(str)
        The calibration file was written (its path).
    """

    calibration_applied = Signal(object)
    calibration_saved = Signal(str)

    #: page order (indices into :meth:`pageIds`)
    PAGE_INTRO, PAGE_LINK, PAGE_PLAN, PAGE_COLLECT, PAGE_RESULTS, PAGE_TRAINING, PAGE_FINISH = range(7)

    def __init__(self, parent=None, *, link: CalibrationSource | None = None, rig_factory=None,
                 settings=None, previous: Calibration | None = None, calibrations_dir=None,
                 recordings_dir=None, choose_save_path=None, choose_log_path=None, plan: CalibrationPlan | None = None,
                 spec: SensorSpec = PB9_01, rig_seed: int = 0, train_seed: int = 0,
                 train_restarts: int = 8, train_max_iter: int = 2000, unattended: bool = True):
        super().__init__(parent)
        require_process_setup("the calibration wizard")  # it starts threads: see ui/process.py
        self.setWindowTitle("Calibrate the scanner")
        self.setWizardStyle(QWizard.WizardStyle.ClassicStyle)
        self.setOption(QWizard.WizardOption.NoBackButtonOnStartPage, True)
        self.setOption(QWizard.WizardOption.HaveHelpButton, False)
        self.link = link
        self._rig_factory = rig_factory or (lambda path, seed: VirtualRigSource(path, spec=self.spec,
                                                                                seed=seed))
        if settings is None:
            from irmap_gui.ui.settings_store import SettingsStore

            settings = SettingsStore()
        self.settings = settings
        self.previous = previous
        self.calibrations_dir = Path(calibrations_dir) if calibrations_dir else default_calibrations_dir()
        self._recordings_dir = Path(recordings_dir) if recordings_dir else None
        self._choose = choose_save_path
        self._choose_log = choose_log_path
        self.offline = None
        self.spec = spec
        # the plan from the profile: the paper's for the PB9-01, the scanner's own range otherwise
        self.initial_plan = plan or plan_for_sensor(spec)
        #: the virtual rig simulates the profile's own scanner, whichever it is
        self.rig_available = True
        self.use_rig = link is None and self.rig_available
        self.rig_seed = int(rig_seed)
        self.train_seed = int(train_seed)
        self.train_restarts = int(train_restarts)
        self.train_max_iter = int(train_max_iter)
        self.unattended_default = bool(unattended)
        self.run: CalibrationRun | None = None
        self.saved_path: Path | None = None
        #: the virtual rig sources this wizard started (their threads end on close)
        self.rig_sources: list = []

        self.intro_page = IntroPage(self)
        self.link_page = LinkPage(self)
        self.plan_page = PlanPage(self)
        self.collect_page = CollectPage(self)
        self.results_page = ResultsPage(self)
        self.training_page = TrainingPage(self)
        self.finish_page = FinishPage(self)
        for page in (self.intro_page, self.link_page, self.plan_page, self.collect_page,
                     self.results_page, self.training_page, self.finish_page):
            self.addPage(page)
        # big enough for four figures side by side, never bigger than the screen
        screen = (parent.screen() if parent is not None else self.screen())
        avail = screen.availableGeometry() if screen is not None else None
        width, height = 1120, 820
        if avail is not None and avail.width() > 0:
            width = min(width, int(avail.width() * 0.95))
            height = min(height, int(avail.height() * 0.92))
        self.resize(width, height)

    # -- collaborators -------------------------------------------------------------
    @property
    def recordings_dir(self) -> Path:
        return self._recordings_dir or default_recordings_dir()

    def choose_save_path(self, parent, suggested: str):
        if self._choose is not None:
            return self._choose(parent, suggested)
        path, _ = QFileDialog.getSaveFileName(parent, "Save the calibration", suggested,
                                              "Calibration (*.json)")
        return path or None

    def choose_log_path(self, parent, suggested: str):
        if self._choose_log is not None:
            return self._choose_log(parent, suggested)
        path, _ = QFileDialog.getOpenFileName(parent, "Open a calibration recording",
                                              suggested or str(self.recordings_dir),
                                              "Recordings (*.irlog)")
        return path or None

    def use_recording(self, path: str, logged) -> CalibrationRun:
        """Make a recorded run (a :class:`~irmap_gui.core.calibration.LoggedRun`) the run."""
        self._end_run("a recorded run is used instead")
        run = CalibrationRun(logged.plan, RecordedRunSource(path))
        stations = list(logged.plan.stations_cm)
        for d, r in zip(logged.table.distances_cm, logged.readings_cm):
            d = float(d)
            if d not in stations:
                stations.append(d)
            run.accepted[stations.index(d)] = np.asarray(r, dtype=float)
        if len(stations) != len(logged.plan.stations_cm):
            run.plan = CalibrationPlan(stations_cm=tuple(stations),
                                       scans_per_station=logged.plan.scans_per_station,
                                       beams=logged.plan.beams, centre_beam=logged.plan.centre_beam)
        run.problems = list(logged.problems)
        self.offline = path
        self.run = run
        return run

    def ensure_run(self) -> CalibrationRun:
        """The current run, or a new one if the scanner or the plan changed."""
        plan = self.plan_page.plan()
        want_rig = self.use_rig
        run = self.run
        if run is not None:
            if want_rig:
                same_source = run.source is not self.link and run.seed == self.rig_seed
            else:
                same_source = run.source is self.link
            if same_source and run.plan == plan and not run.failed:
                return run
            self._end_run("the plan or the scanner changed; a new run starts")
        if want_rig:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            path = unique_path(self.recordings_dir / f"calibration-{stamp}.irlog")
            source = self._rig_factory(path, self.rig_seed)
            self.rig_sources.append(source)
        else:
            source = self.link
        self.run = CalibrationRun(plan, source)
        self.run.seed = self.rig_seed if want_rig else None
        self.collect_page.reset()
        source.begin(plan.to_dict())
        return self.run

    def _end_run(self, note: str | None) -> None:
        run = self.run
        if run is None or run.ended:
            return
        run.ended = True
        self.collect_page.abandon_station()
        if note:
            run.source.note(note)
        run.source.end()
        self.collect_page.detach()
        # closes the rig; for the live link it only stops listening, the link stays up
        run.source.close()
        self.run = None

    # -- closing ---------------------------------------------------------------------
    def done(self, result: int) -> None:
        if result == QWizard.DialogCode.Accepted:
            # QWizard.done validates the Finish page first, which saves the file;
            # if saving failed the wizard stays open on that page
            super().done(result)
            if self.saved_path is None or self.isVisible():
                return
            self.training_page.shutdown()
            self.collect_page.stop()
            cal = self.training_page.calibration
            self.calibration_saved.emit(str(self.saved_path))
            if self.finish_page.remember.isChecked():
                self.settings.set_calibration_path(str(self.saved_path))
                self.settings.sync()
            if self.finish_page.apply.isChecked():
                self.calibration_applied.emit(cal)
            self._end_run(None)
            return
        self.training_page.shutdown()
        self.collect_page.stop()
        # QWizard.done cleans the visited pages up first: a station being
        # collected is ended (not accepted) before the run's end is recorded
        super().done(result)
        self._end_run("calibration cancelled; the previous calibration stays in force")

    @property
    def calibration(self) -> Calibration | None:
        """The trained calibration (None before training finished)."""
        return self.training_page.calibration


def remembered_calibration(settings) -> tuple[Calibration | None, str | None]:
    """The calibration the user asked to load at start-up, and a problem if any.

    Returns ``(calibration, None)``, ``(None, None)`` when none is
    remembered, or ``(None, message)`` when the remembered file cannot be
    read (the message names the file and what is wrong; the paper's
    corrector stays in force).
    """
    path = settings.calibration_path()
    if not path:
        return None, None
    try:
        return Calibration.load(path), None
    except FileNotFoundError:
        return None, f"the calibration {path} remembered from the last run is gone"
    except (OSError, UserError, ValueError) as exc:
        return None, f"cannot load the remembered calibration: {exc}"
