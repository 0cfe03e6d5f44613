"""Serve the live session to Foxglove over its WebSocket protocol (``foxglove-sdk``).

Same topics, schemas and frames as the MCAP export (``docs/exports.md``):
``/map`` (foxglove.Grid), ``/scan`` and ``/scan_corrected``
(foxglove.LaserScan), ``/tf`` (foxglove.FrameTransform), ``/path``
(foxglove.PosesInFrame). The server listens on the loopback interface only
(``127.0.0.1``) unless told otherwise; it is off until :meth:`LiveFoxglove.start`.

:meth:`LiveFoxglove.publish` takes the worker's
:class:`~irmap_gui.core.snapshot.MapSnapshot` objects. It is cheap when no
client is connected (nothing is encoded), sends scans and poses for every new
scan, and the map and path at most every ``map_period_s`` seconds (and at
once to a client that has just subscribed) (a full
351 x 351 grid is about 0.5 MB). The SDK queues messages to its own network
thread, so publishing never waits on a client.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from irmap_gui.core.spec import PB9_01, SensorSpec
from irmap_gui.store import export_mcap as X

DEFAULT_PORT = 8765


class LiveFoxglove:
    """A Foxglove WebSocket server publishing the live map.

    Parameters
    ----------
    port : int
        TCP port (0 = any free port; read :attr:`port` after :meth:`start`).
    host : str
        Interface to bind; loopback by default.
    map_period_s : float
        Shortest interval between two ``/map`` (and ``/path``) messages.
    spec : SensorSpec
        Beam layout and mounting pose of the scanner.
    name : str
        Server name shown by Foxglove.
    """

    def __init__(self, port: int = DEFAULT_PORT, *, host: str = "127.0.0.1",
                 map_period_s: float = 0.5, spec: SensorSpec = PB9_01, name: str = "irmap"):
        if not (0 <= int(port) <= 65535):
            raise ValueError(f"port must be within 0-65535, got {port}")
        self.requested_port = int(port)
        self.host = host
        self.map_period_s = float(map_period_s)
        self.spec = spec
        self.name = name
        self._lock = threading.Lock()
        self._server = None
        self._ch = None
        self._last_scan_index = -1
        self._last_map_t = -np.inf
        self._last_version = -1
        self._map_sent = False

    # -- lifetime ------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def port(self) -> int | None:
        """The port being served, None when stopped."""
        return None if self._server is None else int(self._server.port)

    @property
    def url(self) -> str | None:
        """``ws://host:port`` to open in Foxglove, None when stopped."""
        return None if self._server is None else f"ws://{self.host}:{self.port}"

    def start(self) -> "LiveFoxglove":
        """Start serving (idempotent).

        Raises
        ------
        OSError
            When the port cannot be bound (in use, no permission).
        """
        fg = X._fg()
        ch = fg.channels
        with self._lock:
            if self._server is not None:
                return self
            ctx = fg.Context()
            channels = {
                "tf": ch.FrameTransformChannel(X.TOPIC_TF, context=ctx),
                "scan": ch.LaserScanChannel(X.TOPIC_SCAN, context=ctx),
                "scan_corrected": ch.LaserScanChannel(X.TOPIC_SCAN_CORRECTED, context=ctx),
                "path": ch.PosesInFrameChannel(X.TOPIC_PATH, context=ctx),
                "map": ch.GridChannel(X.TOPIC_MAP, context=ctx),
            }
            try:
                server = fg.start_server(name=self.name, host=self.host,
                                         port=self.requested_port, context=ctx)
            except Exception as exc:  # the SDK raises its own error type for bind failures
                raise OSError(f"cannot serve Foxglove on {self.host}:{self.requested_port}: "
                              f"{exc}") from None
            self._ctx, self._ch, self._server = ctx, channels, server
            self._last_scan_index = -1
            self._last_map_t = -np.inf
            self._last_version = -1
            self._map_sent = False
        return self

    def stop(self) -> None:
        """Stop serving and close the channels (idempotent)."""
        with self._lock:
            server, channels = self._server, self._ch
            self._server = self._ch = None
        if server is not None:
            server.stop()
        for c in (channels or {}).values():
            c.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def has_clients(self) -> bool:
        """True when a client subscribes to at least one topic."""
        chans = self._ch
        return bool(chans) and any(c.has_sinks() for c in chans.values())

    # -- publishing ------------------------------------------------------------
    def publish(self, snapshot, *, now_s: float | None = None, force_map: bool = False) -> bool:
        """Publish what is new in a snapshot. Returns True if anything was sent.

        Call it with the newest snapshot whenever one arrives (and, while
        mapping is paused, now and then with the same one): a snapshot already
        published costs nothing, except that a client subscribing to ``/map``
        later is sent the map at once.

        Parameters
        ----------
        snapshot : MapSnapshot
        now_s : float, optional
            Host time to stamp the messages (default: ``time.time()``).
        force_map : bool
            Send the map now whatever ``map_period_s`` says.
        """
        chans = self._ch
        if chans is None or snapshot is None:
            return False
        map_listened = chans["map"].has_sinks() or chans["path"].has_sinks()
        if not map_listened:
            self._map_sent = False  # a client that subscribes later gets the map at once
        new_version = snapshot.version != self._last_version
        if not new_version and (self._map_sent or not map_listened):
            return False
        self._last_version = snapshot.version
        t_s = time.time() if now_s is None else float(now_s)
        t_ns = X.time_ns(t_s)
        sent = False
        if new_version and snapshot.scan_index != self._last_scan_index:
            self._last_scan_index = snapshot.scan_index
            pose = snapshot.pose
            if pose is not None and chans["tf"].has_sinks():
                m = self.spec.mount
                chans["tf"].log(X.transform_message(X.FRAME_ROBOT, X.FRAME_LASER, m.x_cm, m.y_cm,
                                                    m.theta_rad, t_ns), log_time=t_ns)
                chans["tf"].log(X.transform_message(X.FRAME_MAP, X.FRAME_ROBOT, pose.x_cm,
                                                    pose.y_cm, pose.theta_rad, t_ns),
                                log_time=t_ns)
                sent = True
            if snapshot.raw_ranges_cm is not None and chans["scan"].has_sinks():
                chans["scan"].log(X.laser_scan_message(snapshot.raw_ranges_cm, t_ns, self.spec),
                                  log_time=t_ns)
                sent = True
            if (snapshot.corrected_ranges_cm is not None
                    and chans["scan_corrected"].has_sinks()):
                chans["scan_corrected"].log(
                    X.laser_scan_message(snapshot.corrected_ranges_cm, t_ns, self.spec),
                    log_time=t_ns)
                sent = True
        # the map is rate-limited on the monotonic clock, whatever the stamps say
        mono = time.monotonic()
        if map_listened and (force_map or not self._map_sent
                             or mono - self._last_map_t >= self.map_period_s):
            if chans["map"].has_sinks():
                chans["map"].log(X.grid_message(snapshot.probability(), snapshot.cell_cm,
                                                snapshot.x0_cm, snapshot.y0_cm, t_ns),
                                 log_time=t_ns)
            if chans["path"].has_sinks() and len(snapshot.trajectory):
                chans["path"].log(_path_from_xy(snapshot.trajectory, snapshot.pose, t_ns),
                                  log_time=t_ns)
            self._last_map_t = mono
            self._map_sent = True
            sent = True
        return sent


def _path_from_xy(xy, pose, t_ns: int):
    """PosesInFrame of (N, 2) cm points; headings from the segments, the last from the pose."""
    p = np.asarray(xy, dtype=float).reshape(-1, 2)
    d = np.diff(p, axis=0)
    theta = np.zeros(len(p))
    if len(p) > 1:
        theta[:-1] = np.arctan2(d[:, 1], d[:, 0])
        theta[-1] = theta[-2]
    if pose is not None:
        theta[-1] = pose.theta_rad
    rows = np.column_stack([np.zeros(len(p)), p, theta])
    return X.path_message(rows, t_ns)
