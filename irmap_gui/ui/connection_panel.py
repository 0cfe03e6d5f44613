"""The connection panel: ports, framing, connect/disconnect, identity, options."""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QCheckBox, QComboBox, QDoubleSpinBox, QFormLayout, QHBoxLayout, QLabel, QLineEdit, QPushButton,
    QSizePolicy,
    QStyle, QToolButton, QVBoxLayout, QWidget,
)

from irmap_gui.device.scip_link import SCIP_BAUD
from irmap_gui.pipeline.sources import VIRTUAL_URGS
from irmap_gui.ui.worker import VIRTUAL_ROBOTS

BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
#: framing label -> (bytesize, parity, stopbits)
FRAMINGS = {
    "8N1": (8, "N", 1.0),
    "8E1": (8, "E", 1.0),
    "8O1": (8, "O", 1.0),
    "8N2": (8, "N", 2.0),
    "7E1": (7, "E", 1.0),
    "7O1": (7, "O", 1.0),
}

#: What speaks on a serial port: scanner key -> (label, sensor profile or None).
SCANNERS = {
    "irmap": ("irmap robot (PB9-01)", None),
    "urg": ("Hokuyo URG (SCIP 2.0)", "urg-04lx"),
}

_STATE_STYLE = {
    "disconnected": ("Not connected", "palette(mid)"),
    "connecting": ("Connecting…", "#b07d00"),
    "connected": ("Connected", "#2e7d32"),
    "reconnecting": ("Cable lost — reconnecting…", "#c62828"),
    "lost": ("Disconnected", "#c62828"),
    "failed": ("Could not open the port", "#c62828"),
    "waiting": ("Waits for the mapper…", "#b07d00"),
}


class ConnectionPanel(QWidget):
    """Choose a port (or a virtual robot), its framing, and connect.

    Signals
    -------
    connect_requested(dict)
        ``kind`` ("serial", "urg", "virtual" or "virtual_urg"), ``port`` or
        ``world``, ``baud``, ``bytesize``, ``parity``, ``stopbits``; a URG
        adds ``scanner_baud`` (the rate its port is opened at), ``odom_port``
        (None without one) and ``sensor``; ``baud`` and the framing are then
        the odometry port's.
    disconnect_requested()
    rescan_requested()
    auto_reconnect_toggled(bool)
    record_on_connect_toggled(bool)
    ports_changed(list, list)
        Ports that appeared and ports that went, after a rescan.
    """

    connect_requested = Signal(dict)
    disconnect_requested = Signal()
    rescan_requested = Signal()
    auto_reconnect_toggled = Signal(bool)
    record_on_connect_toggled = Signal(bool)
    ports_changed = Signal(list, list)

    def __init__(self, parent=None, *, virtual_robots: dict | None = None):
        super().__init__(parent)
        self._virtual = dict(VIRTUAL_ROBOTS if virtual_robots is None else virtual_robots)
        self._virtual_urgs = dict(VIRTUAL_URGS if virtual_robots is None else {})
        self._system_ports: list[dict] = []
        self._state = "disconnected"
        style = self.style()

        self.port_combo = QComboBox()
        self.port_combo.setEditable(True)
        self.port_combo.setInsertPolicy(QComboBox.InsertPolicy.NoInsert)
        self.port_combo.setSizeAdjustPolicy(QComboBox.SizeAdjustPolicy.AdjustToMinimumContentsLengthWithIcon)
        self.port_combo.setMinimumContentsLength(14)
        self.port_combo.setToolTip("Serial port (a device path or a pyserial URL such as "
                                   "socket://host:port), or a built-in virtual robot")
        self.port_combo.lineEdit().setPlaceholderText("/dev/ttyUSB0")
        self.rescan_button = QToolButton()
        self.rescan_button.setIcon(style.standardIcon(QStyle.StandardPixmap.SP_BrowserReload))
        self.rescan_button.setToolTip("Scan for serial ports again")
        self.rescan_button.clicked.connect(self.rescan_requested)

        self.baud_combo = QComboBox()
        for b in BAUD_RATES:
            self.baud_combo.addItem(str(b), b)
        self.baud_combo.setCurrentText("115200")
        self.baud_combo.setToolTip("Baud rate (the PB9-01 robot uses 115200)")
        self.framing_combo = QComboBox()
        self.framing_combo.addItems(list(FRAMINGS))
        self.framing_combo.setToolTip("Data bits, parity, stop bits")

        # a serial port's device: the project's robot or a URG scanner (SCIP 2.0)
        self.scanner_combo = QComboBox()
        for key, (label, _sensor) in SCANNERS.items():
            self.scanner_combo.addItem(label, key)
        self.scanner_combo.setToolTip("What is on the serial port: the irmap robot (scans and "
                                      "odometry on one port) or a Hokuyo URG scanner")
        self.scanner_combo.currentIndexChanged.connect(lambda _i: self._update_enabled())
        self._serial_scanner: str | None = None  # the user's choice while a virtual entry shows its own
        # the rate the URG's port is opened at: a URG on USB ignores it, one on
        # RS-232 powers up at 19200 (docs/scip.md); SCIP's SS is not sent
        self.scanner_baud_combo = QComboBox()
        for b in BAUD_RATES:
            self.scanner_baud_combo.addItem(str(b), b)
        self.scanner_baud_combo.setCurrentText(str(SCIP_BAUD))
        self.scanner_baud_combo.setToolTip(
            "The baud rate the URG's port is opened at. A URG on USB (URG-04LX, UTM-30LX) "
            "ignores it; one on RS-232 starts at 19200 after power-on. The scanner's own rate "
            "is not changed (no SCIP SS command is sent).")
        self.odom_port_edit = QLineEdit()
        self.odom_port_edit.setPlaceholderText("none (scan matching)")
        self.odom_port_edit.setToolTip("URG: the robot's serial port for its $ODO frames (Odometry "
                                       "baud and framing apply to it); empty: the scans are placed "
                                       "by scan matching")
        self.odom_port_edit.textChanged.connect(lambda _t: self._update_enabled())

        # the virtual robot's odometry made wrong the way a real robot's is
        self.odom_scale = QDoubleSpinBox()
        self.odom_scale.setRange(-20.0, 20.0)
        self.odom_scale.setSingleStep(0.5)
        self.odom_scale.setDecimals(1)
        self.odom_scale.setSuffix(" %")
        self.odom_scale.setToolTip("Virtual robot: odometry distance scale error (2 % = reads 2 % long)")
        self.odom_drift = QDoubleSpinBox()
        self.odom_drift.setRange(-20.0, 20.0)
        self.odom_drift.setSingleStep(0.25)
        self.odom_drift.setDecimals(2)
        self.odom_drift.setSuffix(" °/m")
        self.odom_drift.setToolTip("Virtual robot: odometry heading drift per metre travelled "
                                   "(counter-clockwise positive)")

        self.connect_button = QPushButton("Connect")
        self.connect_button.setIcon(style.standardIcon(QStyle.StandardPixmap.SP_MediaPlay))
        self.connect_button.setToolTip("Open the port and start mapping (Ctrl+K)")
        self.connect_button.clicked.connect(self._on_connect_clicked)

        self.state_label = QLabel()
        self.state_label.setTextFormat(Qt.TextFormat.RichText)
        self.state_label.setWordWrap(True)  # a long port name must not widen the dock
        self.identity_label = QLabel("—")
        self.identity_label.setWordWrap(True)
        self.identity_label.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.identity_label.setToolTip("What the device reported in its $ID frame")

        self.auto_reconnect_box = QCheckBox("Reconnect automatically")
        self.auto_reconnect_box.setToolTip("When the cable is pulled, keep trying to reopen the "
                                           "port and keep recording into the same log")
        self.auto_reconnect_box.setChecked(True)
        self.auto_reconnect_box.toggled.connect(self.auto_reconnect_toggled)
        self.record_box = QCheckBox("Record when connected")
        self.record_box.setToolTip("Write everything received to a new .irlog as it arrives")
        self.record_box.setChecked(True)
        self.record_box.toggled.connect(self.record_on_connect_toggled)

        port_row = QHBoxLayout()
        port_row.setContentsMargins(0, 0, 0, 0)
        port_row.addWidget(self.port_combo, 1)
        port_row.addWidget(self.rescan_button)
        framing_row = QHBoxLayout()
        framing_row.setContentsMargins(0, 0, 0, 0)
        framing_row.addWidget(self.baud_combo, 1)
        framing_row.addWidget(self.framing_combo)

        form = QFormLayout()
        form.setFieldGrowthPolicy(QFormLayout.FieldGrowthPolicy.AllNonFixedFieldsGrow)
        form.addRow("Port", port_row)
        form.addRow("Scanner", self.scanner_combo)
        form.addRow("Scanner baud", self.scanner_baud_combo)
        form.addRow("Odometry port", self.odom_port_edit)
        self.baud_label = QLabel("Baud")
        form.addRow(self.baud_label, framing_row)
        odom_row = QHBoxLayout()
        odom_row.setContentsMargins(0, 0, 0, 0)
        odom_row.addWidget(self.odom_scale, 1)
        odom_row.addWidget(self.odom_drift, 1)
        form.addRow("Odometry error", odom_row)
        self._form, self._odom_error_row = form, odom_row
        form.addRow("State", self.state_label)
        form.addRow("Device", self.identity_label)

        lay = QVBoxLayout(self)
        lay.addLayout(form)
        lay.addWidget(self.connect_button)
        lay.addWidget(self.auto_reconnect_box)
        lay.addWidget(self.record_box)
        lay.addStretch(1)
        self.setSizePolicy(QSizePolicy.Policy.Preferred, QSizePolicy.Policy.Maximum)
        self._fill_ports()
        self.port_combo.currentIndexChanged.connect(self._on_port_selected)
        self.port_combo.editTextChanged.connect(self._on_port_typed)
        self.set_state("disconnected")

    # -- ports -----------------------------------------------------------
    def _fill_ports(self, keep: str | None = None) -> None:
        keep = self.current_port_key() if keep is None else keep
        combo = self.port_combo
        combo.blockSignals(True)
        combo.clear()
        robot_icon = self.style().standardIcon(QStyle.StandardPixmap.SP_ComputerIcon)
        port_icon = self.style().standardIcon(QStyle.StandardPixmap.SP_DriveNetIcon)
        for world, label in self._virtual.items():
            combo.addItem(robot_icon, label, {"kind": "virtual", "world": world})
            combo.setItemData(combo.count() - 1,
                              "Starts the virtual robot on a pseudo-terminal and connects "
                              "through the same serial path as hardware",
                              Qt.ItemDataRole.ToolTipRole)
        for world, label in self._virtual_urgs.items():
            combo.addItem(robot_icon, label, {"kind": "virtual_urg", "world": world})
            combo.setItemData(combo.count() - 1,
                              "Starts a virtual URG-04LX (SCIP 2.0) and the robot's odometry on "
                              "two pseudo-terminals, and maps with the urg-04lx profile",
                              Qt.ItemDataRole.ToolTipRole)
        for p in self._system_ports:
            text = p["port"] if not p.get("description") or p["description"] in ("n/a", p["port"]) \
                else f"{p['port']} — {p['description']}"
            combo.addItem(port_icon, text, {"kind": "serial", "port": p["port"]})
        idx = self._index_of(keep)
        if idx >= 0:
            combo.setCurrentIndex(idx)
        elif keep and not keep.startswith(("virtual:", "virtual_urg:")):
            combo.setEditText(keep.split(":", 1)[1] if ":" in keep else keep)
        combo.blockSignals(False)
        combo.lineEdit().setCursorPosition(0)  # show the start of a long name

    def _index_of(self, key: str | None) -> int:
        if not key:
            return -1
        for i in range(self.port_combo.count()):
            if _key(self.port_combo.itemData(i)) == key:
                return i
        return -1

    def set_ports(self, ports: list[dict]) -> None:
        """Show the system ports found by a scan (virtual robots stay first)."""
        ports = [p for p in ports if not p.get("virtual") and p.get("kind") != "virtual"
                 and p.get("port")]
        old = {p["port"] for p in self._system_ports}
        new = {p["port"] for p in ports}
        self._system_ports = sorted(ports, key=lambda p: p["port"])
        if old != new:
            self._fill_ports()
            self.ports_changed.emit(sorted(new - old), sorted(old - new))

    def system_ports(self) -> list[str]:
        return [p["port"] for p in self._system_ports]

    def current_port_key(self) -> str:
        data = self.port_combo.currentData()
        text = self.port_combo.currentText().strip()
        if data is not None and self.port_combo.itemText(self.port_combo.currentIndex()) == text:
            return _key(data)
        return f"serial:{text}" if text else ""

    def select_port(self, key: str) -> None:
        """Select ``virtual:<world>`` or ``serial:<path>`` (typing it if unknown)."""
        idx = self._index_of(key)
        if idx >= 0:
            self.port_combo.setCurrentIndex(idx)
        elif key.startswith("serial:"):
            self.port_combo.setCurrentIndex(-1)  # a typed path: not the icon of the entry before
            self.port_combo.setEditText(key[len("serial:"):])
        self.port_combo.lineEdit().setCursorPosition(0)

    def _on_port_typed(self, text: str) -> None:
        combo = self.port_combo
        i = combo.currentIndex()
        if i >= 0 and combo.itemText(i) != text:
            # the text no longer names the selected entry (a virtual robot, a listed
            # port): drop the selection, so the entry's icon does not stay beside a typed path
            edit = combo.lineEdit()
            pos = edit.cursorPosition()
            combo.blockSignals(True)
            combo.setCurrentIndex(-1)
            combo.setEditText(text)
            combo.blockSignals(False)
            edit.setCursorPosition(pos)
        self._update_enabled()

    def _on_port_selected(self, _i: int) -> None:
        self.port_combo.lineEdit().setCursorPosition(0)
        self._update_enabled()

    def _update_enabled(self) -> None:
        live = self._state in ("connected", "connecting", "reconnecting")
        kind = self._selected_kind()
        serial = kind == "serial"
        self._show_scanner_of(kind)
        urg = serial and self.scanner_combo.currentData() == "urg"
        with_odom = bool(self.odom_port_edit.text().strip())
        # a URG's Baud row is its odometry port's, of use only with one
        self.baud_label.setText("Odometry baud" if urg else "Baud")
        self.baud_combo.setEnabled(not live and serial and (with_odom or not urg))
        self.framing_combo.setEnabled(not live and serial and (with_odom or not urg))
        self.scanner_combo.setEnabled(not live and serial)
        self.scanner_baud_combo.setEnabled(not live and urg)
        self.odom_port_edit.setEnabled(not live and urg)
        for w in (self.odom_scale, self.odom_drift):
            w.setEnabled(not live and kind == "virtual")
        # rows that cannot apply to what is selected are not shown at all
        form = self._form
        form.setRowVisible(self.scanner_baud_combo, urg)
        form.setRowVisible(self.odom_port_edit, urg)
        form.setRowVisible(self._odom_error_row, kind == "virtual")

    def _show_scanner_of(self, kind: str) -> None:
        """A virtual entry shows what it is (the robot or a URG); a serial port gets the user's choice back."""
        combo = self.scanner_combo
        want = {"virtual": "irmap", "virtual_urg": "urg"}.get(kind)
        if want is None:
            if self._serial_scanner is None:
                return
            want, self._serial_scanner = self._serial_scanner, None
        elif self._serial_scanner is None:
            self._serial_scanner = combo.currentData()
        if combo.currentData() != want:
            combo.blockSignals(True)
            combo.setCurrentIndex(combo.findData(want))
            combo.blockSignals(False)

    def _selected_kind(self) -> str:
        key = self.current_port_key()
        return key.partition(":")[0] if key else "serial"

    # -- connect ---------------------------------------------------------
    def port_spec(self) -> dict | None:
        """What Connect would open, or None when no port is given."""
        key = self.current_port_key()
        if not key:
            return None
        bytesize, parity, stopbits = FRAMINGS[self.framing_combo.currentText()]
        spec = {"baud": int(self.baud_combo.currentData()), "bytesize": bytesize,
                "parity": parity, "stopbits": stopbits, "key": key}
        kind, _, value = key.partition(":")
        if kind == "virtual_urg":
            spec = {"kind": "virtual_urg", "world": value, "key": key}
        elif kind == "virtual":
            spec.update(kind="virtual", world=value)
            for k in ("baud", "bytesize", "parity", "stopbits"):
                spec.pop(k)
            if self.odom_scale.value():
                spec["odom_scale"] = self.odom_scale.value() / 100.0
            if self.odom_drift.value():
                spec["odom_drift"] = self.odom_drift.value()
        elif self.scanner_combo.currentData() == "urg":
            odom = self.odom_port_edit.text().strip() or None
            spec.update(kind="urg", port=value, odom_port=odom,
                        scanner_baud=int(self.scanner_baud_combo.currentData()),
                        sensor=SCANNERS["urg"][1])
        else:
            spec.update(kind="serial", port=value)
        return spec

    def remembered(self, spec: dict) -> dict:
        """What the settings keep of a connection, for :meth:`restore` at the next start."""
        out = {"port": spec.get("key", ""), "baud": spec.get("baud", 115200)}
        if spec.get("kind") in ("serial", "urg"):
            out.update(scanner="urg" if spec["kind"] == "urg" else "irmap",
                       scanner_baud=int(self.scanner_baud_combo.currentData()),
                       odom_port=self.odom_port_edit.text().strip())
        return out

    def restore(self, conn: dict) -> None:
        """Show a saved connection (:meth:`remembered`); unknown values keep the defaults."""
        for combo, value in ((self.baud_combo, conn.get("baud")),
                             (self.scanner_baud_combo, conn.get("scanner_baud"))):
            i = combo.findData(value)
            if i >= 0:
                combo.setCurrentIndex(i)
        if self.scanner_combo.findData(conn.get("scanner")) >= 0:
            self._serial_scanner = conn["scanner"]  # what a serial port shows (_show_scanner_of)
        self.odom_port_edit.setText(str(conn.get("odom_port") or ""))
        if conn.get("port"):
            self.select_port(conn["port"])
        self._update_enabled()

    def _on_connect_clicked(self) -> None:
        if self._state in ("connected", "connecting", "reconnecting"):
            self.disconnect_requested.emit()
            return
        spec = self.port_spec()
        if spec is None:
            self.state_label.setText("<span style='color:#c62828'>Choose a port first</span>")
            return
        self.set_state("connecting")
        self.connect_requested.emit(spec)

    @property
    def state(self) -> str:
        return self._state

    def set_state(self, state: str, detail: str = "") -> None:
        """``disconnected``, ``connecting``, ``connected``, ``reconnecting``, ``lost``, ``failed`` or ``waiting`` (the demo, for the mapper)."""
        self._state = state
        text, colour = _STATE_STYLE[state]
        full = f"{text}: {detail}" if detail else text
        # the port is in the combo above; a reason (why it was lost) is worth a line
        shown = full if state in ("lost", "failed") else text
        self.state_label.setText(f"<b style='color:{colour}'>●</b> {_html(shown)}")
        self.state_label.setToolTip(full)
        self._fit_wrapped_labels()
        live = state in ("connected", "connecting", "reconnecting")
        style = self.style()
        self.connect_button.setText("Disconnect" if live else "Connect")
        self.connect_button.setIcon(style.standardIcon(
            QStyle.StandardPixmap.SP_MediaStop if live else QStyle.StandardPixmap.SP_MediaPlay))
        for w in (self.port_combo, self.rescan_button):
            w.setEnabled(not live)
        self._update_enabled()
        if state in ("disconnected",):
            self.set_identity(None)

    def resizeEvent(self, event) -> None:  # noqa: N802 - Qt's name
        super().resizeEvent(event)
        self._fit_wrapped_labels()

    def _fit_wrapped_labels(self) -> None:
        """A wrapped label asks for the height of all its lines at its width.

        The panel takes no more height than its size hint, and a word-wrapped
        label's hint counts its lines at a width of its own choosing, wider
        than the dock's: a device's identity or a long reason for a lost link
        would lose their last lines. The height depends on the width only, so
        this settles at once.
        """
        for label in (self.state_label, self.identity_label):
            w = label.width()
            if w > 0:
                label.setMinimumHeight(0)  # the height of the text, not of the minimum set before
                label.setMinimumHeight(label.heightForWidth(w))

    def set_identity(self, identity: dict | None) -> None:
        self._set_identity(identity)
        self._fit_wrapped_labels()

    def _set_identity(self, identity: dict | None) -> None:
        if not identity:
            self.identity_label.setText("—")
            return
        model = identity.get("model", "?")
        fw = identity.get("firmware", "?")
        n = identity.get("n_beams", "?")
        period = identity.get("scan_period_ms", "?")
        proto = identity.get("protocol", "?")
        self.identity_label.setText(f"{model}, firmware {fw}\n"
                                    f"protocol {proto}, {n} beams, {period} ms/scan")


def _key(data) -> str:
    if not data:
        return ""
    if data.get("kind") in ("virtual", "virtual_urg"):
        return f"{data['kind']}:{data['world']}"
    return f"serial:{data['port']}"


def _html(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
