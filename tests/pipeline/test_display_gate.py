"""The display gate: mapping waits between scans while the GUI draws a frame, never longer."""

from __future__ import annotations

import math
import threading

from irmap_gui.core.spec import PB9_01
from irmap_gui.pipeline import Pipeline
from irmap_gui.pipeline.display_gate import DisplayGate


def test_an_open_gate_does_not_wait():
    gate = DisplayGate(max_hold_s=60.0)
    gate.wait()
    assert gate.is_open and gate.waited_s == 0.0


def test_the_end_of_the_frame_lets_the_waiting_worker_go_on():
    gate = DisplayGate(max_hold_s=60.0)
    gate.frame_started()
    waiting = threading.Event()

    def worker():
        waiting.set()
        gate.wait()

    t = threading.Thread(target=worker)
    t.start()
    assert waiting.wait(10.0)
    gate.frame_done()
    t.join(10.0)
    assert not t.is_alive(), "frame_done did not release the worker"
    assert gate.waited_s < 30.0  # released by the frame's end, not by the 60 s hold


def test_a_frame_that_never_ends_holds_the_worker_at_most_max_hold():
    gate = DisplayGate(max_hold_s=0.02)
    gate.frame_started()
    gate.wait()  # no frame_done: the hold runs out
    assert gate.is_open
    assert gate.frames == 1 and gate.waited_s < 5.0
    gate.wait()  # open until the next frame begins
    gate.frame_started()
    assert not gate.is_open and gate.frames == 2


class _CountingGate(DisplayGate):
    def __init__(self):
        super().__init__()
        self.looks = 0

    def wait(self) -> None:
        self.looks += 1
        super().wait()


def test_the_pipeline_looks_at_the_gate_after_every_scan(tmp_path, short_log, fake_clock):
    p = Pipeline(spec=PB9_01, recordings_dir=tmp_path, clock=fake_clock)
    p.display_gate = gate = _CountingGate()
    p.open_log(short_log)
    p.set_speed(None)
    p.play(True)
    p.pump(deadline=math.inf)
    assert p.position == p.n_scans > 0
    assert gate.looks == p.n_scans
    p.close()
