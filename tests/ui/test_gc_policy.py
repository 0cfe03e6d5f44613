"""Garbage is collected in the GUI thread only (ui/gc_policy.py)."""

from __future__ import annotations

import gc
import threading
import weakref

from PySide6.QtCore import QObject

from irmap_gui.ui.gc_policy import collect_in_gui_thread

TIMEOUT_MS = 30000


class _Node:
    def __init__(self):
        self.qobject = QObject()  # a Qt object in a reference cycle, like a closed dialog's
        self.me = self


def test_cycles_made_and_dropped_in_a_worker_thread_are_collected_in_the_gui_thread(qtbot):
    collector = collect_in_gui_thread()
    assert collect_in_gui_thread() is collector  # one per process
    assert not gc.isenabled()
    where = []
    kept = []
    done = threading.Event()

    def work():
        node = _Node()
        weakref.finalize(node, lambda: where.append(threading.current_thread().name))
        del node  # now only the cycle holds it
        # allocate (and keep) far past every generation's threshold: the
        # automatic collector would have run here, in this thread, many times
        # (kept: freeing them would take the counts back under the thresholds)
        kept.append([[i] for i in range(50 * gc.get_threshold()[0] * gc.get_threshold()[1])])
        done.set()

    t = threading.Thread(target=work, name="irmap-test-allocator")
    t.start()
    t.join(TIMEOUT_MS / 1000)
    assert done.is_set() and where == []  # nothing collected in the worker
    qtbot.waitUntil(lambda: where != [], timeout=TIMEOUT_MS)
    assert where == [threading.main_thread().name]
    assert collector.collections > 0


def test_it_is_refused_off_the_gui_thread():
    errors = []

    def call():
        try:
            collect_in_gui_thread()
        except RuntimeError as exc:
            errors.append(str(exc))

    t = threading.Thread(target=call)
    t.start()
    t.join(10)
    assert errors and "GUI thread" in errors[0]


def test_the_application_freezes_what_survives_its_first_full_collection(qapp):
    from irmap_gui.ui.gc_policy import GuiThreadCollector

    collector = GuiThreadCollector(qapp, freeze_survivors=True)
    collector.timer.stop()
    collector.threshold = (-1, -1, -1)  # every generation past its threshold: a full collection
    try:
        assert gc.get_freeze_count() == 0
        collector.check()
        assert collector.frozen and gc.get_freeze_count() > 0
        n = gc.get_freeze_count()
        collector.check()  # later full collections freeze nothing more
        assert gc.get_freeze_count() == n
    finally:
        gc.unfreeze()  # the other tests run with nothing frozen
        collector.deleteLater()
        gc.disable()


def test_without_the_application_s_choice_nothing_is_frozen(qapp):
    from irmap_gui.ui.gc_policy import GuiThreadCollector

    collector = GuiThreadCollector(qapp)
    collector.timer.stop()
    collector.threshold = (-1, -1, -1)
    try:
        collector.check()
        assert not collector.frozen and gc.get_freeze_count() == 0
    finally:
        collector.deleteLater()
        gc.disable()
