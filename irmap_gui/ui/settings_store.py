"""What the app remembers between runs (``QSettings``).

Window layout, last port and serial framing, last folder, recent logs, the
mapper settings and the driving limits. With ``IRMAP_NO_USER_SETTINGS=1`` (the
test suite sets it) nothing touches the user's real settings: an INI file in
a temporary folder is used instead.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from PySide6.QtCore import QSettings

ORGANIZATION = "irmap"
APPLICATION = "irmap-gui"
MAX_RECENT = 10


class SettingsStore:
    """Typed access to the app's ``QSettings``.

    Parameters
    ----------
    path : str or Path or None
        An INI file to use instead of the platform's settings (tests, portable
        installs). When None and ``IRMAP_NO_USER_SETTINGS`` is set, a fresh
        temporary INI file is used.
    """

    def __init__(self, path: str | os.PathLike | None = None):
        if path is None and os.environ.get("IRMAP_NO_USER_SETTINGS"):
            self._tmp = tempfile.TemporaryDirectory(prefix="irmap-settings-")
            path = Path(self._tmp.name) / "irmap-gui.ini"
        if path is not None:
            self.qsettings = QSettings(str(path), QSettings.Format.IniFormat)
        else:
            self.qsettings = QSettings(QSettings.Format.IniFormat, QSettings.Scope.UserScope,
                                       ORGANIZATION, APPLICATION)

    @property
    def path(self) -> str:
        return self.qsettings.fileName()

    # -- plain values ----------------------------------------------------
    def value(self, key: str, default=None, type_=None):
        v = self.qsettings.value(key, default)
        if v is None:
            return default
        if type_ is bool:
            if isinstance(v, str):
                return v.lower() in ("1", "true", "yes", "on")
            return bool(v)
        if type_ is not None:
            try:
                return type_(v)
            except (TypeError, ValueError):
                return default
        return v

    def set_value(self, key: str, value) -> None:
        self.qsettings.setValue(key, value)

    def sync(self) -> None:
        self.qsettings.sync()

    # -- window ----------------------------------------------------------
    def window_geometry(self):
        return self.qsettings.value("window/geometry")

    def window_state(self):
        return self.qsettings.value("window/state")

    def save_window(self, geometry, state) -> None:
        self.qsettings.setValue("window/geometry", geometry)
        self.qsettings.setValue("window/state", state)

    # -- files -----------------------------------------------------------
    def last_folder(self) -> str:
        return str(self.value("paths/last_folder", str(Path.home())))

    def set_last_folder(self, folder: str | os.PathLike) -> None:
        self.set_value("paths/last_folder", str(folder))

    def recent_files(self) -> list[str]:
        raw = self.value("paths/recent", "[]")
        try:
            items = json.loads(raw) if isinstance(raw, str) else list(raw)
        except (TypeError, ValueError):
            return []
        return [str(p) for p in items if isinstance(p, str)][:MAX_RECENT]

    def add_recent_file(self, path: str | os.PathLike) -> list[str]:
        p = str(Path(path).resolve())
        items = [x for x in self.recent_files() if x != p]
        items.insert(0, p)
        items = items[:MAX_RECENT]
        self.set_value("paths/recent", json.dumps(items))
        return items

    def clear_recent_files(self) -> None:
        self.set_value("paths/recent", "[]")

    # -- connection ------------------------------------------------------
    def connection(self) -> dict:
        return {
            "port": str(self.value("connection/port", "")),
            "baud": self.value("connection/baud", 115200, int),
            "bytesize": self.value("connection/bytesize", 8, int),
            "parity": str(self.value("connection/parity", "N")),
            "stopbits": self.value("connection/stopbits", 1.0, float),
            "auto_reconnect": self.value("connection/auto_reconnect", True, bool),
            "record_on_connect": self.value("connection/record_on_connect", True, bool),
            # a serial port's scanner (irmap robot or URG), a URG's baud and odometry port
            "scanner": str(self.value("connection/scanner", "irmap")),
            "scanner_baud": self.value("connection/scanner_baud", 115200, int),
            "odom_port": str(self.value("connection/odom_port", "")),
        }

    def set_connection(self, **values) -> None:
        for k, v in values.items():
            self.set_value(f"connection/{k}", v)

    # -- mapper ----------------------------------------------------------
    def mapper_settings(self) -> dict:
        """The saved mapper settings as plain values ({} if none)."""
        raw = self.value("mapper/settings", "")
        if not raw:
            return {}
        try:
            d = json.loads(raw)
        except (TypeError, ValueError):
            return {}
        return d if isinstance(d, dict) else {}

    def set_mapper_settings(self, d: dict) -> None:
        self.set_value("mapper/settings", json.dumps(d))

    def calibration_path(self) -> str:
        return str(self.value("mapper/calibration", ""))

    def set_calibration_path(self, path: str) -> None:
        self.set_value("mapper/calibration", str(path))
