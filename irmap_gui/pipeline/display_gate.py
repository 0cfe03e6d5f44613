"""The display gate: the mapping thread steps aside while the GUI draws a frame.

The GUI thread and the mapping thread share the interpreter lock. While the
worker runs Python (decoding a log, assembling scans), every time the GUI
thread needs the lock back (each item painted, each Qt call that released
it) it waits up to the switch interval: a frame of 2-5 ms of the GUI's own
work took 10-40 ms on the wall. So the GUI closes the gate for the length of
a frame (taking the patch, painting the window) and the worker, which looks
at the gate between scans, waits outside the lock until it opens again: the
frame then runs at the speed of its own work, and mapping loses about that
time.

A frame that never ends (a window that is not painted) holds the worker at
most :attr:`DisplayGate.max_hold_s`; the gate then stays open until the next
frame begins.
"""

from __future__ import annotations

import threading
import time

#: The longest the worker waits for one frame, s.
MAX_HOLD_S = 0.025


class DisplayGate:
    """Closed while the GUI draws a frame; the mapping thread waits at it between scans.

    Parameters
    ----------
    max_hold_s : float
        The longest one frame holds the worker.
    clock : callable () -> float
        Monotonic seconds.
    """

    def __init__(self, max_hold_s: float = MAX_HOLD_S, clock=time.monotonic):
        self.max_hold_s = float(max_hold_s)
        self._clock = clock
        self._open = threading.Event()
        self._open.set()
        self._closed_at = 0.0
        #: frames begun, and the worker's total wait at the gate (s): for benchmarks
        self.frames = 0
        self.waited_s = 0.0

    @property
    def is_open(self) -> bool:
        return self._open.is_set()

    def frame_started(self) -> None:
        """The GUI begins a frame (GUI thread): the worker waits from its next scan on."""
        if self._open.is_set():
            self._closed_at = self._clock()
            self.frames += 1
            self._open.clear()

    def frame_done(self) -> None:
        """The frame is on screen (GUI thread): the worker goes on."""
        self._open.set()

    def wait(self) -> None:
        """Wait while a frame is being drawn, at most ``max_hold_s`` for one (worker thread)."""
        if self._open.is_set():
            return
        t0 = self._clock()
        left = self._closed_at + self.max_hold_s - t0
        if left > 0:
            self._open.wait(left)  # outside the interpreter lock
        self._open.set()  # this frame has had its time
        self.waited_s += self._clock() - t0
