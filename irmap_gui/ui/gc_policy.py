"""Python's cyclic garbage collector runs in the GUI thread only.

Left to itself, the collector runs in whichever thread happens to allocate
when a generation's threshold is crossed: often the mapping worker's or the
serial reader's. Collecting there frees the wrappers of GUI objects that died
in reference cycles (a closed dialog, a replaced view) in the wrong thread.
Shiboken then destroys their QObjects from that thread; a destructor that
takes a Qt lock and then waits for the interpreter lock, while the GUI thread
holds the interpreter lock and waits for the same Qt lock (deleting the
objects it was handed), deadlocks the whole application, for good.

So, as pyqtgraph recommends (``pyqtgraph.util.garbage_collector``), the
automatic collector is turned off once a window exists and a timer in the GUI
thread collects instead, generation by generation with the collector's own
thresholds: the same collections, in the one thread where they are safe.

A full collection looks at every object the program holds: with the mapper's
compiled kernels, the modules and the Qt wrappers loaded, ~166,000 objects
and ~120 ms of the GUI thread, a frozen window each time. The application
(``irmap-gui``, and the GUI benchmark measuring it) therefore freezes what
survives the first full collection (``gc.freeze``): the program itself,
which lives as long as the process; later full collections look only at
what came after (0.1 ms). The tests leave it off, so that windows made by
one test never outlive it.
"""

from __future__ import annotations

import gc

from PySide6.QtCore import QCoreApplication, QObject, QThread, QTimer

INTERVAL_MS = 500

_collector: "GuiThreadCollector | None" = None


class GuiThreadCollector(QObject):
    """Collects garbage on a timer in the GUI thread (see the module docstring).

    Parameters
    ----------
    parent : QObject
        The application: the collector lives as long as it.
    interval_ms : int
        How often the generation counts are looked at.
    freeze_survivors : bool
        Freeze what survives the first full collection (see the module docstring).
    """

    def __init__(self, parent: QObject, interval_ms: int = INTERVAL_MS, freeze_survivors: bool = False):
        super().__init__(parent)
        self.threshold = gc.get_threshold()
        self.collections = 0
        self.freeze_survivors = bool(freeze_survivors)
        self.frozen = False
        self.timer = QTimer(self)
        self.timer.setInterval(int(interval_ms))
        self.timer.timeout.connect(self.check)
        gc.disable()
        self.timer.start()

    def check(self) -> None:
        """Collect the generations whose counts are past their thresholds."""
        c0, c1, c2 = gc.get_count()
        t0, t1, t2 = self.threshold
        if c0 <= t0:
            return
        generation = 0
        if c1 > t1:
            generation = 2 if c2 > t2 else 1
        gc.collect(generation)
        self.collections += 1
        if generation == 2 and self.freeze_survivors and not self.frozen:
            gc.freeze()
            self.frozen = True


def collector_running() -> bool:
    """Whether a collector runs for the current application."""
    if _collector is None:
        return False
    try:
        return _collector.timer.isActive() and _collector.parent() is QCoreApplication.instance()
    except RuntimeError:  # its C++ object went with an earlier application
        return False


def collect_in_gui_thread(freeze_survivors: bool = False) -> GuiThreadCollector:
    """Make the GUI thread the only one that collects garbage (idempotent).

    ``freeze_survivors``: freeze what survives the first full collection
    (the application's choice; see the module docstring).

    Call it from the GUI thread once a ``QApplication`` exists, before any
    worker thread starts: :func:`irmap_gui.ui.process.setup_process` does.

    Raises
    ------
    RuntimeError
        Without an application, or from another thread.
    """
    global _collector
    app = QCoreApplication.instance()
    if app is None:
        raise RuntimeError("collect_in_gui_thread needs a QApplication")
    if QThread.currentThread() is not app.thread():
        raise RuntimeError("collect_in_gui_thread must be called from the GUI thread")
    alive = _collector is not None
    if alive:
        try:
            alive = _collector.timer.isActive()
        except RuntimeError:  # its C++ object went with an earlier application
            alive = False
    if not alive:
        _collector = GuiThreadCollector(app, freeze_survivors=freeze_survivors)
    else:
        gc.disable()  # something turned it on again
        _collector.freeze_survivors = _collector.freeze_survivors or freeze_survivors
    return _collector
