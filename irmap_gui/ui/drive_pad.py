"""Drive the robot from the app: an on-screen pad, keys, a speed limit, a stop.

The pad turns held directions into velocity commands ``(v, omega)`` and
repeats them every ``repeat_ms`` while held: the robot stops by itself when
commands stop coming (a 0.5 s watchdog on the virtual robot, as on real
ones), so a lost key release can never leave it running. Releasing every
direction, the Stop button, Escape, or the window losing focus send a stop.
"""

from __future__ import annotations

import math

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QKeySequence
from PySide6.QtWidgets import (
    QFormLayout, QGridLayout, QLabel, QPushButton, QSizePolicy, QSlider, QStyle, QToolButton,
    QVBoxLayout, QWidget,
)

#: direction -> (forward sign, turn sign); turn positive = counter-clockwise (left)
DIRECTIONS = {
    "forward": (1, 0),
    "back": (-1, 0),
    "left": (0, 1),
    "right": (0, -1),
    "forward_left": (1, 1),
    "forward_right": (1, -1),
}

#: keys of the pad (the arrows drive only while connected live)
DRIVE_KEYS = {
    Qt.Key.Key_W: "forward", Qt.Key.Key_Up: "forward",
    Qt.Key.Key_S: "back", Qt.Key.Key_Down: "back",
    Qt.Key.Key_A: "left", Qt.Key.Key_Left: "left",
    Qt.Key.Key_D: "right", Qt.Key.Key_Right: "right",
    Qt.Key.Key_Q: "forward_left", Qt.Key.Key_E: "forward_right",
}


class DrivePad(QWidget):
    """On-screen pad with speed and turn-rate limits.

    Signals
    -------
    drive_requested(float, float)
        Forward speed in cm/s and turn rate in rad/s (counter-clockwise).
    stop_requested()
        Stop now (``HALT``).
    """

    drive_requested = Signal(float, float)
    stop_requested = Signal()

    def __init__(self, parent=None, *, max_speed_cm_s: float = 40.0, repeat_ms: int = 200):
        super().__init__(parent)
        self._held: set[str] = set()
        self._active = False
        self.repeat = QTimer(self)
        self.repeat.setInterval(int(repeat_ms))
        self.repeat.timeout.connect(self._send)

        self.speed_slider = QSlider(Qt.Orientation.Horizontal)
        self.speed_slider.setRange(1, int(max_speed_cm_s))
        self.speed_slider.setValue(18)
        self.speed_slider.setToolTip("Speed limit of the pad and keys (the paper's robot drove at "
                                     "about 18.4 cm/s)")
        self.speed_label = QLabel()
        self.turn_slider = QSlider(Qt.Orientation.Horizontal)
        self.turn_slider.setRange(5, 90)
        self.turn_slider.setValue(30)
        self.turn_slider.setToolTip("Turn-rate limit of the pad and keys")
        self.turn_label = QLabel()
        self.speed_slider.valueChanged.connect(self._limits_changed)
        self.turn_slider.valueChanged.connect(self._limits_changed)

        style = self.style()
        grid = QGridLayout()
        grid.setSpacing(2)
        self.buttons: dict[str, QToolButton] = {}
        layout = {
            "forward_left": (0, 0, "↖", "Forward and left (Q)"),
            "forward": (0, 1, "▲", "Forward (W or ↑)"),
            "forward_right": (0, 2, "↗", "Forward and right (E)"),
            "left": (1, 0, "⟲", "Turn left on the spot (A or ←)"),
            "right": (1, 2, "⟳", "Turn right on the spot (D or →)"),
            "back": (2, 1, "▼", "Back (S or ↓)"),
        }
        for name, (r, c, text, tip) in layout.items():
            b = QToolButton()
            b.setText(text)
            b.setToolTip(tip)
            b.setMinimumSize(36, 32)
            b.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Fixed)
            b.pressed.connect(lambda n=name: self.press(n))
            b.released.connect(lambda n=name: self.release(n))
            grid.addWidget(b, r, c)
            self.buttons[name] = b
        self.stop_button = QPushButton("STOP")
        self.stop_button.setIcon(style.standardIcon(QStyle.StandardPixmap.SP_BrowserStop))
        self.stop_button.setToolTip("Stop the robot now (Esc). Works whenever a device is connected.")
        self.stop_button.setStyleSheet(
            "QPushButton { background: #c62828; color: white; font-weight: bold; border-radius: 4px;"
            " padding: 4px; } QPushButton:disabled { background: palette(mid); }")
        self.stop_button.clicked.connect(self.stop)
        grid.addWidget(self.stop_button, 1, 1)

        form = QFormLayout()
        form.addRow("Speed", self.speed_slider)
        form.addRow("", self.speed_label)
        form.addRow("Turn", self.turn_slider)
        form.addRow("", self.turn_label)
        hint = QLabel("Hold W A S D (or the arrows) to drive; Esc stops.")
        hint.setWordWrap(True)
        hint.setStyleSheet("color: palette(mid);")

        lay = QVBoxLayout(self)
        lay.addLayout(grid)
        lay.addLayout(form)
        lay.addWidget(hint)
        lay.addStretch(1)
        self._limits_changed()
        self.set_active(False)

    # -- state -----------------------------------------------------------
    @property
    def speed_limit_cm_s(self) -> float:
        return float(self.speed_slider.value())

    @property
    def turn_limit_rad_s(self) -> float:
        return math.radians(self.turn_slider.value())

    @property
    def active(self) -> bool:
        return self._active

    @property
    def held(self) -> frozenset:
        return frozenset(self._held)

    def set_active(self, on: bool) -> None:
        """Enable driving (connected live) or not."""
        was = self._active
        self._active = bool(on)
        for b in self.buttons.values():
            b.setEnabled(self._active)
        self.stop_button.setEnabled(self._active)
        if was and not self._active:
            self._held.clear()
            self.repeat.stop()

    def velocity(self) -> tuple[float, float]:
        """(v cm/s, omega rad/s) for the directions held now."""
        fwd = sum(DIRECTIONS[d][0] for d in self._held)
        turn = sum(DIRECTIONS[d][1] for d in self._held)
        fwd = max(-1, min(1, fwd))
        turn = max(-1, min(1, turn))
        return fwd * self.speed_limit_cm_s, turn * self.turn_limit_rad_s

    # -- input -----------------------------------------------------------
    def press(self, direction: str) -> None:
        if not self._active or direction not in DIRECTIONS:
            return
        self._held.add(direction)
        self._send()
        self.repeat.start()

    def release(self, direction: str) -> None:
        if direction not in self._held:
            return
        self._held.discard(direction)
        if self._held:
            self._send()
        else:
            self.repeat.stop()
            self.stop_requested.emit()

    def stop(self) -> None:
        """Stop at once (always sent, even with nothing held)."""
        self._held.clear()
        self.repeat.stop()
        self.stop_requested.emit()

    def key_press(self, key) -> bool:
        """Handle a drive key; True if it was one."""
        d = DRIVE_KEYS.get(key)
        if d is None:
            if key == Qt.Key.Key_Escape and self._active:
                self.stop()
                return True
            return False
        self.press(d)
        return self._active

    def key_release(self, key) -> bool:
        d = DRIVE_KEYS.get(key)
        if d is None:
            return False
        self.release(d)
        return self._active

    def _send(self) -> None:
        if not self._held:
            return
        v, w = self.velocity()
        self.drive_requested.emit(v, w)

    def _limits_changed(self, *_):
        self.speed_label.setText(f"≤ {self.speed_slider.value()} cm/s")
        self.turn_label.setText(f"≤ {self.turn_slider.value()} °/s")
        if self._held:
            self._send()


STOP_SHORTCUT = QKeySequence(Qt.Key.Key_Escape)
