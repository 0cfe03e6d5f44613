"""The desktop application's process-wide set-up, in one place.

Some choices hold for the whole process, not for one window: who collects
garbage, how long a thread keeps the interpreter lock, how pyqtgraph reads
images, whether the foxglove SDK may log from its native threads. They are
made once, by :func:`setup_process`, which ``irmap-gui``'s ``main`` calls
right after creating the ``QApplication`` (and the UI tests' conftest before
the first test). Windows that start threads do not make these choices; they
call :func:`require_process_setup`, which fails with a clear message when the
set-up did not run, instead of quietly running without its protections.
"""

from __future__ import annotations

import gc
import sys

from PySide6.QtCore import QCoreApplication

from irmap_gui.ui import gc_policy

#: The longest a thread keeps the interpreter lock when another asks for it, s.
#: The worker thread runs Python most of the time; at Python's default (5 ms)
#: it would hold the lock that long each time the GUI thread asks for it, and a
#: frame asks many times (PySide releases the lock around Qt calls): 1 ms keeps
#: the GUI responsive.
SWITCH_INTERVAL_S = 0.001

#: The application :func:`setup_process` ran for (a test may make another).
_set_up_for: QCoreApplication | None = None


def setup_process(freeze_program: bool = False) -> None:
    """Make the process-wide choices of the desktop application (idempotent).

    - garbage is collected in the GUI thread only (:mod:`irmap_gui.ui.gc_policy`);
    - the interpreter's switch interval is at most :data:`SWITCH_INTERVAL_S`;
    - pyqtgraph runs on PySide6 with row-major images (:mod:`irmap_gui.ui.pg_setup`);
    - the foxglove SDK logs nothing, so its native threads never take the
      interpreter lock (:func:`irmap_gui.store.export_mcap.sdk`).

    Call it from the GUI thread once a ``QApplication`` exists, before any
    window or worker thread is made. ``freeze_program``: what survives the
    first full collection is frozen, so that later ones do not stall the
    GUI thread (the application's choice; :mod:`irmap_gui.ui.gc_policy`).

    Raises
    ------
    RuntimeError
        Without an application, or from another thread.
    """
    global _set_up_for
    gc_policy.collect_in_gui_thread(freeze_program)  # checks the application and the thread
    if sys.getswitchinterval() > SWITCH_INTERVAL_S:
        sys.setswitchinterval(SWITCH_INTERVAL_S)
    from irmap_gui.ui import pg_setup  # noqa: F401  (configures pyqtgraph on import)
    from irmap_gui.store import export_mcap

    export_mcap.sdk()
    _set_up_for = QCoreApplication.instance()


def process_is_set_up() -> bool:
    """Whether :func:`setup_process` ran for this application and still holds."""
    app = QCoreApplication.instance()
    return (app is not None and app is _set_up_for and gc_policy.collector_running()
            and not gc.isenabled() and sys.getswitchinterval() <= SWITCH_INTERVAL_S)


def require_process_setup(who: str) -> None:
    """Fail clearly when :func:`setup_process` did not run (windows call it).

    Raises
    ------
    RuntimeError
        Naming ``who`` and what to call.
    """
    if not process_is_set_up():
        what = ("the garbage collector was turned on again" if _set_up_for is not None
                and QCoreApplication.instance() is _set_up_for and gc.isenabled()
                else "irmap_gui.ui.process.setup_process() did not run for this application")
        raise RuntimeError(
            f"{who} needs the process set-up: {what}. Call setup_process() from the GUI "
            "thread once the QApplication exists, before making windows (irmap-gui's main "
            "and the UI tests' conftest do)")
