"""The first start: the mapper's kernels compile in a background thread while the window shows.

numba compiles the scan kernel on its first call, 15-50 s on a 2-core
machine with an empty cache (``NUMBA_CACHE_DIR``), well under a second from
the cache afterwards. Nobody waits for it: until it is ready the mappers
call the same kernels written in plain numpy
(:mod:`irmap_gui.core.numpy_fallback`, some ten times slower, the same map
to ulps), so the demo's robot connects at once and its scans are mapped
from the first one; the compiled kernels take over at the next call once
this thread has built them. The window says so meanwhile: *preparing the
mapper (first start only)*, with the step and the seconds so far.

The compile runs in a plain daemon thread, not a ``QThread``: quitting
while it runs must not wait for it (nor abort on a ``QThread`` destroyed
while running); numba writes its cache files whole (a temporary file
renamed), so an interrupted compile leaves none half-written.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from PySide6.QtCore import QObject, Signal

#: The steps, as the status bar names them.
STEPS = ("loading the mapper", "compiling the scan kernel")


def compile_mapper(mapping: str = "bayes", progress=None) -> float:
    """Build a mapper and map one made-up scan: every kernel compiled or loaded from the cache.

    ``progress(step_index)`` is called before each of :data:`STEPS`. Returns the seconds taken.
    """
    t0 = time.perf_counter()
    if progress is not None:
        progress(0)
    from irmap_gui.core import numpy_fallback
    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.core.spec import PB9_01

    with numpy_fallback.compiling_here():
        from irmap_gui.core import kernels  # noqa: F401  (numba's import, in this thread)

        mapper = Mapper(MapperSettings(mapping=mapping), spec=PB9_01)
        if progress is not None:
            progress(1)
        ranges = np.linspace(30.0, 250.0, PB9_01.n_beams)
        ranges[::7] = np.nan  # no-return beams too: their branch compiles as well
        mapper.step((0.0, 0.0, 0.0), ranges)
        mapper.get_state(compact=True)  # the checkpoints' observed box
    return time.perf_counter() - t0


class MapperWarmup(QObject):
    """Runs :func:`compile_mapper` in a daemon thread; its signals arrive queued in the GUI thread.

    Once the compile is over the mappers switch from the plain kernels to the
    compiled ones (:func:`irmap_gui.core.numpy_fallback.compiled_ready`).

    Signals
    -------
    step(int)
        The step of :data:`STEPS` begun.
    finished(float, str)
        Seconds taken and an error text ("" when the mapper is ready).
    """

    step = Signal(int)
    finished = Signal(float, str)

    def __init__(self, mapping: str = "bayes", parent=None):
        # no Qt parent: the thread holds this object for as long as it runs,
        # so a compile that outlives the window still has a sender to emit
        # from (its receivers are gone, the signal goes nowhere)
        super().__init__()
        self.owner = parent
        self.mapping = mapping
        self._thread = threading.Thread(target=self._run, name="irmap-mapper-warmup", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        t0 = time.perf_counter()
        try:
            seconds = compile_mapper(self.mapping, self._emit_step)
        except Exception as exc:  # the plain kernels go on mapping
            self._emit_finished(time.perf_counter() - t0, f"could not prepare the mapper: {exc}")
            return
        from irmap_gui.core import numpy_fallback

        numpy_fallback.compiled_ready()
        self._emit_finished(seconds, "")

    def _emit_step(self, k: int) -> None:
        self.step.emit(k)

    def _emit_finished(self, seconds: float, error: str) -> None:
        self.finished.emit(seconds, error)
