"""The main window's frames, told to the mapping worker (:mod:`irmap_gui.pipeline.display_gate`).

A frame is the redraw timer's tick that takes a map patch, then the window's
paint: Qt paints every widget of a window in one ``UpdateRequest`` of the
top-level window, so the mixin closes the gate for that event. A window
that is hidden or minimised draws nothing and never closes the gate.
"""

from __future__ import annotations

from PySide6.QtCore import QEvent


class FrameGateMixin:
    """Closes the worker's display gate while the window draws (a mixin of ``MainWindow``)."""

    def _display_gate(self):
        pipeline = getattr(getattr(self, "worker", None), "pipeline", None)
        return getattr(pipeline, "display_gate", None)

    def _frame_started(self) -> None:
        """A tick took a patch: the worker waits until the window has painted it."""
        gate = self._display_gate()
        if gate is not None and self.isVisible() and not self.isMinimized():
            gate.frame_started()

    def event(self, event) -> bool:
        if event.type() != QEvent.Type.UpdateRequest:
            return super().event(event)
        gate = self._display_gate()
        if gate is None:
            return super().event(event)
        gate.frame_started()
        try:
            return super().event(event)
        finally:
            gate.frame_done()
