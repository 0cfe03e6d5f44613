"""While the kernels compile, the plain ones map; quitting meanwhile neither waits for the
compile nor aborts."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import pytest

from conftest import REPO, TIMEOUT_MS
from irmap_gui.core import numpy_fallback
from irmap_gui.ui import mapper_warmup


@pytest.fixture
def endless_compile(monkeypatch):
    """A compile that goes on until the test lets it end (a cold cache on a slow machine)."""
    release = threading.Event()
    entered = threading.Event()
    real = mapper_warmup.compile_mapper

    def compile_mapper(mapping, progress=None):
        progress(0)
        progress(1)
        entered.set()
        release.wait(TIMEOUT_MS / 1000)
        return real(mapping, None)

    monkeypatch.setattr(mapper_warmup, "compile_mapper", compile_mapper)
    numpy_fallback.use_until_compiled()
    yield entered, release
    release.set()
    numpy_fallback.compiled_ready()


def test_the_demo_is_mapped_while_the_kernels_compile(qtbot, make_window, endless_compile):
    entered, release = endless_compile
    win = make_window()
    win.start_mapper_warmup()
    win.connect_demo("lecture_room")
    assert entered.wait(TIMEOUT_MS / 1000)
    # the plain kernels map: scans arrive while the compile is still going on
    qtbot.waitUntil(lambda: win.worker.pipeline.position >= 5, timeout=TIMEOUT_MS)
    assert numpy_fallback.active() and not win.mapper_ready
    qtbot.waitUntil(lambda: win.prep_label.isVisible(), timeout=TIMEOUT_MS)
    release.set()
    qtbot.waitUntil(lambda: win.mapper_ready, timeout=TIMEOUT_MS)
    assert not numpy_fallback.active()  # the compiled kernels took over
    n = win.worker.pipeline.position
    qtbot.waitUntil(lambda: win.worker.pipeline.position >= n + 5, timeout=TIMEOUT_MS)


def test_quitting_during_the_compile_does_not_wait_for_it(qtbot, make_window, endless_compile):
    entered, release = endless_compile
    win = make_window()
    win.start_mapper_warmup()
    win.connect_demo("lecture_room")
    assert entered.wait(TIMEOUT_MS / 1000)
    qtbot.waitUntil(lambda: win.worker.pipeline.position >= 2, timeout=TIMEOUT_MS)
    warmup = win._warmup
    assert win.shutdown(timeout_ms=TIMEOUT_MS)  # the mapping thread stopped; the compile runs on
    assert warmup._thread.is_alive() and warmup._thread.daemon
    win.close()
    win.deleteLater()
    qtbot.waitUntil(lambda: not win.isVisible(), timeout=TIMEOUT_MS)
    release.set()  # the compile ends after the window: nobody to tell, nothing breaks
    warmup._thread.join(TIMEOUT_MS / 1000)
    assert not warmup._thread.is_alive() and not numpy_fallback.active()


@pytest.mark.slow
def test_quit_after_during_a_cold_compile_exits_cleanly_with_a_map(tmp_path):
    """A real cold start (empty numba cache) quit long before the compile can be over."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), IRMAP_NO_USER_SETTINGS="1",
               XDG_DATA_HOME=str(tmp_path), XDG_CONFIG_HOME=str(tmp_path), QT_QPA_PLATFORM="offscreen")
    out = subprocess.run([sys.executable, "-m", "irmap_gui.ui.app", "--demo", "--quit-after", "4"],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "QThread" not in out.stderr
    status = json.loads(out.stdout.strip().splitlines()[-1])
    assert status["scans_mapped"] > 0 and status["first_map_s"] is not None, status
