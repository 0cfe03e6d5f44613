"""Replay controls: play/pause, step, speed, seek slider with scan and time, loop."""

from __future__ import annotations

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QComboBox, QHBoxLayout, QLabel, QSlider, QStyle, QToolButton, QWidget,
)

from irmap_gui.ui.worker import REPLAY_SPEEDS


def format_time(t_s: float) -> str:
    """``m:ss.s`` (or ``h:mm:ss``) of a replay time.

    >>> format_time(83.25)
    '1:23.2'
    """
    if not t_s == t_s or t_s < 0:  # NaN
        t_s = 0.0
    if t_s >= 3600:
        h, rem = divmod(int(t_s), 3600)
        m, s = divmod(rem, 60)
        return f"{h}:{m:02d}:{s:02d}"
    m, s = divmod(t_s, 60.0)
    return f"{int(m)}:{s:04.1f}"


def speed_label(speed) -> str:
    if speed is None:
        return "Max"
    return f"×{speed:g}"


class ReplayControls(QWidget):
    """A strip of replay controls.

    The slider's value is the number of scans mapped (0 = empty map,
    ``n_scans`` = the whole log).

    Signals
    -------
    play_toggled(bool)
    step_requested(int)
        -1 or +1 scan.
    seek_requested(int)
        Scans to have mapped.
    speed_changed(object)
        A factor (0.25 … 16) or None for as fast as possible.
    loop_toggled(bool)
    """

    play_toggled = Signal(bool)
    step_requested = Signal(int)
    seek_requested = Signal(int)
    speed_changed = Signal(object)
    loop_toggled = Signal(bool)

    def __init__(self, parent=None):
        super().__init__(parent)
        style = self.style()
        self._n = 0
        self._duration = 0.0
        self._playing = False
        self._times = None

        def tool(icon, tip):
            b = QToolButton()
            b.setIcon(style.standardIcon(icon))
            b.setToolTip(tip)
            b.setAutoRaise(True)
            return b

        self.back_button = tool(QStyle.StandardPixmap.SP_MediaSeekBackward, "Back one scan (←)")
        self.back_button.setAutoRepeat(True)
        self.back_button.clicked.connect(lambda: self.step_requested.emit(-1))
        self.play_button = tool(QStyle.StandardPixmap.SP_MediaPlay, "Play / pause (Space)")
        self.play_button.clicked.connect(lambda: self.play_toggled.emit(not self._playing))
        self.forward_button = tool(QStyle.StandardPixmap.SP_MediaSeekForward, "Forward one scan (→)")
        self.forward_button.setAutoRepeat(True)
        self.forward_button.clicked.connect(lambda: self.step_requested.emit(1))

        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setRange(0, 0)
        self.slider.setToolTip("Seek: the map is rebuilt at that scan")
        self.slider.setPageStep(50)
        self.slider.valueChanged.connect(self._on_slider_value)
        self.slider.sliderReleased.connect(self._on_slider_released)
        self._seek_timer = QTimer(self)
        self._seek_timer.setSingleShot(True)
        self._seek_timer.setInterval(60)  # coalesce seeks while dragging
        self._seek_timer.timeout.connect(lambda: self.seek_requested.emit(self.slider.value()))

        self.position_label = QLabel()
        self.position_label.setMinimumWidth(200)
        self.position_label.setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
        self.position_label.setToolTip("Scans mapped of the log, and replay time (recorded times)")

        self.speed_combo = QComboBox()
        for s in REPLAY_SPEEDS:
            self.speed_combo.addItem(speed_label(s), s)
        self.speed_combo.setCurrentIndex(REPLAY_SPEEDS.index(1.0))
        self.speed_combo.setToolTip("Replay speed: recorded time ×0.25 … ×16, or as fast as possible")
        self.speed_combo.currentIndexChanged.connect(
            lambda i: self.speed_changed.emit(self.speed_combo.itemData(i)))

        self.loop_button = tool(QStyle.StandardPixmap.SP_BrowserReload, "Loop: start again at the end")
        self.loop_button.setCheckable(True)
        self.loop_button.toggled.connect(self.loop_toggled)

        lay = QHBoxLayout(self)
        lay.setContentsMargins(6, 2, 6, 2)
        for w in (self.back_button, self.play_button, self.forward_button):
            lay.addWidget(w)
        lay.addWidget(self.slider, 1)
        lay.addWidget(self.position_label)
        lay.addWidget(self.speed_combo)
        lay.addWidget(self.loop_button)
        self.set_log(0, 0.0)

    # -- state from the worker ---------------------------------------------
    @property
    def n_scans(self) -> int:
        return self._n

    @property
    def playing(self) -> bool:
        return self._playing

    def set_log(self, n_scans: int, duration_s: float) -> None:
        self._n = int(n_scans)
        self._duration = float(duration_s)
        self.slider.blockSignals(True)
        self.slider.setRange(0, self._n)
        self.slider.setValue(0)
        self.slider.blockSignals(False)
        self.setEnabled(self._n > 0)
        self._show_position(0, 0.0)

    def set_position(self, scans_mapped: int, t_s: float) -> None:
        if not self.slider.isSliderDown() and not self._seek_timer.isActive():
            self.slider.blockSignals(True)
            self.slider.setValue(int(scans_mapped))
            self.slider.blockSignals(False)
        self._show_position(int(scans_mapped), t_s)

    def set_playing(self, on: bool) -> None:
        self._playing = bool(on)
        icon = QStyle.StandardPixmap.SP_MediaPause if on else QStyle.StandardPixmap.SP_MediaPlay
        self.play_button.setIcon(self.style().standardIcon(icon))
        self.play_button.setToolTip(("Pause" if on else "Play") + " (Space)")

    def speed(self):
        return self.speed_combo.currentData()

    def set_speed(self, speed) -> None:
        i = self.speed_combo.findData(speed)
        if i >= 0:
            self.speed_combo.setCurrentIndex(i)

    def _show_position(self, k: int, t_s: float) -> None:
        self.position_label.setText(
            f"scan {k} / {self._n}   {format_time(t_s)} / {format_time(self._duration)}")

    # -- user --------------------------------------------------------------
    def _on_slider_value(self, v: int) -> None:
        # the time shown catches up when the worker reports the new position
        self._seek_timer.start()

    def _on_slider_released(self) -> None:
        self._seek_timer.stop()
        self.seek_requested.emit(self.slider.value())
