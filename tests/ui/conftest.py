"""Fixtures for the application-shell tests: a main window with its worker,
a temporary settings file and recordings folder, and small logs."""

from __future__ import annotations

import threading

import pytest

# REPO, SAMPLE_LOG and straight_map: for the tests, which import them from here
from short_logs import REPO, SAMPLE_LOG, straight_map, write_short_log  # noqa: F401

TIMEOUT_MS = 30000


@pytest.fixture(autouse=True, scope="session")
def _process_set_up(qapp):
    """As in the app (ui/process.py), from the first UI test on: tests that
    start workers without a window would otherwise let a worker thread
    collect the GUI objects earlier tests left in cycles, and deadlock."""
    import gc

    from irmap_gui.ui.process import setup_process

    setup_process()
    yield
    gc.collect()  # what is left, here and now, while the application still exists


@pytest.fixture
def recordings_dir(tmp_path):
    d = tmp_path / "recordings"
    d.mkdir()
    return d


@pytest.fixture
def short_log(tmp_path_factory):
    """A 120-scan log of the lecture room, recorded by the simulator faster than real time."""
    return write_short_log(tmp_path_factory.mktemp("logs") / "short.irlog")


class Dialogs:
    """File dialogs that answer from a queue instead of asking."""

    def __init__(self):
        self.answers: list[str] = []

    def open_file(self, caption, folder, filt):
        return self.answers.pop(0) if self.answers else ""

    def save_file(self, caption, default, filt):
        return self.answers.pop(0) if self.answers else ""


@pytest.fixture
def make_window(qtbot, tmp_path, recordings_dir):
    """Build MainWindows with a real worker thread; shut down at the end."""
    from irmap_gui.ui.main_window import MainWindow
    from irmap_gui.ui.settings_store import SettingsStore
    from irmap_gui.ui.worker import MappingWorker

    made = []

    def make(*, confirm=None, dialogs=None, worker_kw=None, settings_store=None, **kw):
        worker_kw = dict(worker_kw or {})
        worker_kw.setdefault("virtual_speed", 4.0)

        def factory(settings, corrector, spec, rec_dir):
            w = MappingWorker(settings, corrector, spec=spec, recordings_dir=rec_dir, **worker_kw)
            made_workers.append(w)
            return w

        store = settings_store or SettingsStore(tmp_path / f"settings-{len(made)}.ini")
        kw.setdefault("check_recovery", False)
        win = MainWindow(factory, settings_store=store, recordings_dir=recordings_dir,
                         confirm=confirm or (lambda title, text: True),
                         file_dialogs=dialogs or Dialogs(), **kw)
        qtbot.addWidget(win)
        win.show()
        made.append(win)
        return win

    made_workers: list = []
    yield make
    for win in made:
        win.shutdown()


def wait_scans(qtbot, win, n, timeout=TIMEOUT_MS):
    qtbot.waitUntil(lambda: win.snapshot is not None and win.snapshot.scan_index >= n, timeout=timeout)


def non_daemon_threads():
    return {t for t in threading.enumerate() if t is not threading.main_thread()}
