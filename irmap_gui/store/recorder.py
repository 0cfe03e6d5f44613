"""The one recorder: what a source received and sent, and the host's events, into an ``.irlog``.

:class:`Recorder` sits on the bytes before framing, so every byte is logged,
good or bad: :meth:`Recorder.rx` splits them into one ``RX`` record per
received line, :meth:`Recorder.tx` writes a command sent, :meth:`Recorder.event`
a host event. The live link, ``irmap record``, the virtual calibration rig and
``irmap simulate --log`` all record through it; the file format itself is
:class:`irmap_gui.store.irlog.LogWriter`'s.

A recording in progress can have a marker file ``<log>.recording`` beside it
(the writer's process id, start time and port) until :meth:`Recorder.close`;
:func:`find_unsaved_recordings` finds the markers of writers that died, so the
application can offer the recordings they left behind.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from pathlib import Path

from irmap_gui.store.irlog import LineRecorder, LogWriter

_MARKER_SUFFIX = ".recording"

#: Organisation and application names of the desktop application's data folder.
_APP_ORG = "irmap"
_APP_NAME = "irmap-gui"


# --------------------------------------------------------------------------
# the recordings folder and crash recovery
# --------------------------------------------------------------------------
def _app_data_dir() -> Path:
    """The desktop application's data folder, where the platform keeps such folders.

    The same folder Qt's ``AppDataLocation`` names for the application
    (organisation ``irmap``, application ``irmap-gui``), found without Qt.
    """
    home = Path.home()
    if sys.platform == "win32":
        base = Path(os.environ.get("APPDATA") or home / "AppData" / "Roaming")
    elif sys.platform == "darwin":
        base = home / "Library" / "Application Support"
    else:
        xdg = os.environ.get("XDG_DATA_HOME", "")
        base = Path(xdg) if xdg and os.path.isabs(xdg) else home / ".local" / "share"
    return base / _APP_ORG / _APP_NAME


def default_recordings_dir() -> Path:
    """Where recordings go unless the user chose a folder.

    ``IRMAP_RECORDINGS_DIR`` overrides it; with ``IRMAP_NO_USER_SETTINGS``
    (tests) a temporary folder; otherwise the application data folder's
    ``recordings``.
    """
    env = os.environ.get("IRMAP_RECORDINGS_DIR")
    if env:
        return Path(env)
    if os.environ.get("IRMAP_NO_USER_SETTINGS"):
        # tests and scripts that keep away from the user's files
        import tempfile

        return Path(tempfile.gettempdir()) / f"irmap-recordings-{os.getpid()}"
    return _app_data_dir() / "recordings"


def new_recording_path(folder: Path) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path(folder) / f"irmap-{stamp}.irlog"
    n = 1
    while path.exists() or path.with_name(path.name + _MARKER_SUFFIX).exists():
        n += 1
        path = Path(folder) / f"irmap-{stamp}-{n}.irlog"
    return path


def _pid_alive(pid: int) -> bool:
    if sys.platform == "win32":  # os.kill(pid, 0) would end the process there
        import ctypes

        kernel32 = ctypes.windll.kernel32
        handle = kernel32.OpenProcess(0x1000, False, pid)  # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return False
        code = ctypes.c_ulong()
        ok = kernel32.GetExitCodeProcess(handle, ctypes.byref(code))
        kernel32.CloseHandle(handle)
        return bool(ok) and code.value == 259  # STILL_ACTIVE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def find_unsaved_recordings(folder: Path) -> list[dict]:
    """Recordings whose writer stopped without closing them (a crash).

    A recording in progress has a marker file ``<log>.recording`` holding the
    writer's process id; a marker whose process is gone marks a recording
    that was never closed.

    Returns
    -------
    list of dict
        ``{"path": Path, "marker": Path, "started": str, "port": str,
        "size": int}``, newest first.
    """
    folder = Path(folder)
    out = []
    if not folder.is_dir():
        return out
    for marker in folder.glob("*" + _MARKER_SUFFIX):
        try:
            info = json.loads(marker.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            info = {}
        pid = info.get("pid")
        if isinstance(pid, int) and pid != os.getpid() and _pid_alive(pid):
            continue  # another instance is still recording into it
        if isinstance(pid, int) and pid == os.getpid():
            continue
        log = marker.with_name(marker.name[: -len(_MARKER_SUFFIX)])
        if not log.exists():
            marker.unlink(missing_ok=True)
            continue
        out.append({
            "path": log,
            "marker": marker,
            "started": str(info.get("started", "")),
            "port": str(info.get("port", "")),
            "size": log.stat().st_size,
        })
    out.sort(key=lambda d: d["path"].stat().st_mtime, reverse=True)
    return out


def forget_recording_marker(info: dict) -> None:
    Path(info["marker"]).unlink(missing_ok=True)


# --------------------------------------------------------------------------
# the recorder
# --------------------------------------------------------------------------
class Recorder:
    """The ``.irlog`` being written, safe to call from a link's reader thread.

    Parameters
    ----------
    path : path-like
        The new log; an existing file is refused unless ``overwrite``.
    port : str
        Names the source in the header (unless ``meta`` is given) and the marker.
    meta : dict, optional
        The header's metadata; by default ``{"port": port, "app": "irmap-gui"}``.
        A ``created_utc`` in it replaces the current time (reproducible files).
    marker : bool
        Keep a ``<log>.recording`` marker beside the log until :meth:`close`
        (crash recovery, :func:`find_unsaved_recordings`).
    overwrite : bool
        Replace an existing log.
    fsync_every : int
        Also ``fsync`` every N records (0: only on close).
    make_folder : bool
        Create the log's folder when it does not exist.
    max_pending : int
        A received line longer than this many bytes is written in pieces of
        this size (bounded memory and record size; replay gets the same
        bytes back, and the decoder's output does not depend on the pieces).

    Writing errors (``OSError``, ``ValueError``) reach the caller, who
    decides whether the session goes on without recording.
    """

    def __init__(self, path, port: str = "", *, meta: dict | None = None, marker: bool = True,
                 overwrite: bool = False, fsync_every: int = 0, make_folder: bool = True,
                 max_pending: int = 4096):
        self.path = Path(path)
        if make_folder:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self.max_pending = int(max_pending)
        self.marker: Path | None = None
        if marker:
            self.marker = self.path.with_name(self.path.name + _MARKER_SUFFIX)
            self.marker.write_text(json.dumps({
                "pid": os.getpid(),
                "started": time.strftime("%Y-%m-%d %H:%M:%S"),
                "port": port,
            }), encoding="utf-8")
        self._lock = threading.Lock()
        try:
            self._writer: LogWriter | None = LogWriter(
                self.path, meta={"port": port, "app": "irmap-gui"} if meta is None else meta,
                overwrite=overwrite, fsync_every=fsync_every)
        except BaseException:
            if self.marker is not None:
                self.marker.unlink(missing_ok=True)
            raise
        self._log = self._writer
        self._lines = LineRecorder(self._writer, self.max_pending)
        # ports that share the log, each with its own partial line (see rx)
        self._streams: dict[str, LineRecorder] = {}
        #: Complete lines received so far.
        self.lines = 0

    @property
    def records(self) -> int:
        """Records written so far (the header not counted)."""
        return self._log.records

    @property
    def closed(self) -> bool:
        return self._writer is None

    def rx(self, data: bytes, host_t: float, stream: str | None = None) -> None:
        """Bytes received at ``host_t``: one ``RX`` record per line, ``\\n`` included.

        ``stream`` names one of several ports writing into this one log (a
        URG's scanner port and the robot's odometry port): each stream keeps
        its own partial line, so a line of one is never glued to half a line
        of another, whichever reader thread comes first.
        """
        with self._lock:
            if self._writer is not None:
                self.lines += self._splitter(stream).feed(data, host_t)

    def _splitter(self, stream: str | None) -> LineRecorder:
        if stream is None:
            return self._lines
        lines = self._streams.get(stream)
        if lines is None:
            lines = self._streams[stream] = LineRecorder(self._writer, self.max_pending)
        return lines

    def end_of_reception(self, host_t: float | None = None, stream: str | None = None) -> None:
        """Write a partial last line (the link went away mid-line, or reception stopped).

        Every stream's, or only ``stream``'s when given.
        """
        with self._lock:
            if self._writer is not None:
                t = time.time() if host_t is None else host_t
                if stream is None:
                    self._flush_pending(t)
                else:
                    self._splitter(stream).flush(t)

    def _flush_pending(self, host_t: float) -> None:
        self._lines.flush(host_t)
        for lines in self._streams.values():
            lines.flush(host_t)

    def tx(self, line: bytes, host_t: float) -> None:
        """A command line sent at ``host_t``."""
        with self._lock:
            if self._writer is not None:
                self._writer.write_tx(line, host_t)

    def event(self, name: str, host_t: float | None = None, **fields) -> None:
        """A host event (``station_begin``, ``note``, ...); JSON-serialisable fields."""
        with self._lock:
            if self._writer is not None:
                self._writer.write_event(name, host_t, **fields)

    def link_event(self, event, **connected_fields) -> None:
        """A link's ``connected`` / ``disconnected`` event, as a recording keeps them.

        ``event`` has ``kind``, ``host_t_s``, ``port`` and ``reason`` (a
        :class:`irmap_gui.device.link.LinkEvent`). A disconnect first writes
        the partial line received last, so replay ends the stream where the
        link did. Other kinds are not recorded.
        """
        if event.kind == "connected":
            self.event("connected", event.host_t_s, port=event.port, **connected_fields)
        elif event.kind == "disconnected":
            with self._lock:
                if self._writer is None:
                    return
                self._flush_pending(event.host_t_s)
                self._writer.write_event("disconnected", event.host_t_s, reason=event.reason)

    def close(self) -> None:
        """Write a pending partial line, close the log and remove the marker. Idempotent."""
        with self._lock:
            w, self._writer = self._writer, None
            if w is None:
                return
            try:
                self._flush_pending(time.time())
            finally:
                w.close()
        if self.marker is not None:
            self.marker.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
