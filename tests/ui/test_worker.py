"""The mapping worker: the Qt shell over the pipeline (its thread, its commands, its signals).

What the pipeline does is tested without Qt in tests/pipeline; here, that the
worker runs it in its thread, connects every command and relays every event.
"""

from __future__ import annotations

from PySide6.QtCore import QThread

from conftest import SAMPLE_LOG, TIMEOUT_MS, wait_scans
from irmap_gui.core.spec import PB9_01
from irmap_gui.ui.worker import MappingWorker, WorkerCommands


def _started(worker):
    thread = QThread()
    worker.moveToThread(thread)
    thread.started.connect(worker.start)
    worker.finished.connect(thread.quit)
    thread.start()
    return thread


def test_the_worker_stops_on_its_event_in_the_middle_of_a_remap(qtbot, tmp_path):
    worker = MappingWorker(spec=PB9_01, recordings_dir=tmp_path)
    thread = _started(worker)
    try:
        cmds = WorkerCommands()
        worker.connect_commands(cmds)
        cmds.open_log.emit(SAMPLE_LOG)
        cmds.seek.emit(635)  # a long job: map the whole log
        qtbot.waitUntil(lambda: worker.pipeline.position > 20, timeout=TIMEOUT_MS)
        worker.request_stop()
        assert thread.wait(TIMEOUT_MS)
        assert worker.pipeline.position < 635  # it stopped part-way, on the event
    finally:
        worker.request_stop()
        thread.quit()
        thread.wait(TIMEOUT_MS)


def test_commands_run_in_the_worker_thread_and_events_come_back_as_signals(qtbot, tmp_path, short_log):
    worker = MappingWorker(spec=PB9_01, recordings_dir=tmp_path, checkpoint_interval=25)
    thread = _started(worker)
    try:
        cmds = WorkerCommands()
        worker.connect_commands(cmds)
        opened = []
        worker.log_opened.connect(opened.append)
        with qtbot.waitSignal(worker.log_opened, timeout=TIMEOUT_MS):
            cmds.open_log.emit(short_log)
        qtbot.waitUntil(lambda: len(opened) == 1, timeout=TIMEOUT_MS)
        assert opened[0]["n_scans"] == 120 and opened[0]["path"] == str(short_log)
        with qtbot.waitSignal(worker.replay_position_changed, timeout=TIMEOUT_MS,
                              check_params_cb=lambda i, t: i == 60):
            cmds.seek.emit(60)
        # the GUI thread takes the patches the worker's thread publishes
        qtbot.waitUntil(lambda: worker.take_patch() is not None, timeout=TIMEOUT_MS)
        with qtbot.waitSignal(worker.error_occurred, timeout=TIMEOUT_MS,
                              check_params_cb=lambda text: "between 0.25 and 16" in text):
            cmds.set_speed.emit(40.0)
        with qtbot.waitSignal(worker.playing_changed, timeout=TIMEOUT_MS,
                              check_params_cb=lambda on: on):
            cmds.play.emit(True)
        with qtbot.waitSignal(worker.finished, timeout=TIMEOUT_MS):
            cmds.shutdown.emit()
        assert thread.wait(TIMEOUT_MS)
        assert worker.thread() is not thread  # handed back, to be deleted from the GUI thread
    finally:
        worker.request_stop()
        thread.quit()
        thread.wait(TIMEOUT_MS)


def test_every_command_has_its_slot():
    """connect_commands connects each WorkerCommands signal to the worker's slot of that name."""
    from PySide6.QtCore import Signal

    names = [n for n, v in vars(WorkerCommands).items() if isinstance(v, Signal)]
    assert len(names) == 22  # resume_tour is the newest
    cmds = WorkerCommands()
    worker = MappingWorker(spec=PB9_01)
    worker.connect_commands(cmds)
    for name in names:
        assert callable(getattr(worker, name)), name
    mo = cmds.metaObject()
    signals = {bytes(mo.method(i).name()).decode(): mo.method(i)
               for i in range(mo.methodOffset(), mo.methodCount())}
    assert sorted(signals) == sorted(names)
    assert all(cmds.isSignalConnected(m) for m in signals.values())
    worker.shutdown()


class _BrokenCorrector:
    """A corrector whose every use fails (a bug in a trained network, say)."""

    def correct_cm(self, reading_cm):
        raise RuntimeError("corrector exploded")

    def __call__(self, reading_m):
        raise RuntimeError("corrector exploded")


def test_a_failing_mapper_is_reported_once_and_the_worker_goes_on(qtbot, make_window, short_log):
    from irmap_gui.core.corrector import PAPER_CORRECTOR

    win = make_window()
    win.commands.apply_settings.emit(win.worker.settings, _BrokenCorrector(), None)
    win.open_log(short_log)
    qtbot.waitUntil(lambda: win.replay_controls.n_scans > 0, timeout=TIMEOUT_MS)
    win.seek(30)
    qtbot.waitUntil(lambda: any("corrector exploded" in t for _, t in win.message_log.messages()),
                    timeout=TIMEOUT_MS)
    errors = [t for lvl, t in win.message_log.messages() if lvl == "error"]
    assert len(errors) == 1 and "mapping failed at scan" in errors[0]
    # the worker is alive: the paper's corrector maps the log again
    win.commands.apply_settings.emit(win.worker.settings, PAPER_CORRECTOR, None)
    win.seek(30)
    qtbot.waitUntil(lambda: win.snapshot is not None and win.snapshot.scan_index == 30
                    and win.snapshot.counts.sum() > 0, timeout=TIMEOUT_MS)


def test_the_window_holds_the_worker_while_it_draws_a_frame(qtbot, make_window, short_log):
    """A tick that takes a patch closes the display gate, the window's paint opens it again."""
    from irmap_gui.pipeline.display_gate import DisplayGate

    calls = []

    class Spy(DisplayGate):
        def frame_started(self):
            calls.append(("start", self.is_open))
            super().frame_started()

        def frame_done(self):
            calls.append(("done", self.is_open))
            super().frame_done()

    win = make_window()
    win.worker.pipeline.display_gate = gate = Spy(max_hold_s=60.0)
    win.open_log(short_log)
    qtbot.waitUntil(lambda: win.replay_controls.n_scans > 0, timeout=TIMEOUT_MS)
    win.toggle_play()
    wait_scans(qtbot, win, 5)
    qtbot.waitUntil(lambda: ("done", False) in calls, timeout=TIMEOUT_MS)
    first = calls.index(("start", True))
    assert ("done", False) in calls[first:], "a frame began and was never ended by a paint"
    assert gate.frames > 0
    qtbot.waitUntil(lambda: gate.is_open, timeout=TIMEOUT_MS)  # painted: the worker goes on
