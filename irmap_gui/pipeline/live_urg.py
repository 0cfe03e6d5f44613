"""The live pipeline's URG: a scanner port and an optional odometry port, combined by time.

A real URG (``{"kind": "urg", "port": ..., "odom_port": ... or None,
"sensor": "urg-04lx"}``) and the virtual URG-04LX (``kind: "virtual_urg"``,
the same after its two ptys are made) open through :meth:`UrgLive._open_urg`.

A URG has no odometry of its own: the scanner's port gives scans over SCIP
2.0 (:class:`~irmap_gui.device.scip_link.ScipLink`, which sets the scanner up
itself), the robot's port its ``$ODO`` frames (a
:class:`~irmap_gui.device.link.SerialLink` that listens before it sends
``START``), and :class:`~irmap_gui.device.combine.ScanOdometryCombiner` pairs
them by host time. The map takes the port spec's profile (``urg-04lx`` by default): identity corrector
(``correction="raw"``) and the profile's R_max.

The connection is recorded like the robot's (``_start_recording`` before
the links open, so the scanner's set-up is in the log): the same
:class:`~irmap_gui.store.recorder.Recorder`, the header ``irmap record
--scip`` writes (``protocol: scip2``, the scanner's baud, ``odom_port``),
each port a stream of its own so every record is a whole line of one port.

A part of :class:`~irmap_gui.pipeline.live.LiveLink`; both links' reader
threads only write to the recorder and queue into the pipeline's inbox.
"""

from __future__ import annotations

from dataclasses import replace

#: The virtual URGs the port list offers: world name -> label.
VIRTUAL_URGS = {
    "lecture_room": "Virtual URG-04LX — lecture room (with odometry)",
}


class UrgLive:
    """Open, feed and close a URG and its optional odometry port (``kind: "urg"`` or ``"virtual_urg"``)."""

    _odo_link = None
    _combiner = None

    def _open_virtual_urg(self, port_spec: dict) -> None:
        """The virtual URG: its two ptys are made first, then opened like real ports."""
        from irmap_gui.device import virtual_urg

        world = port_spec.get("world", "lecture_room")
        try:
            # speed 1: scans are timed by the scanner's clock, odometry by its arrival
            self._virtual = virtual_urg.start_pty(world, seed=int(port_spec.get("seed", 0)),
                                                  speed=float(port_spec.get("speed", 1.0)),
                                                  odometry=True)
        except Exception as exc:  # the simulator failed to start: say so, keep running
            self._emit("error_occurred", f"could not start the virtual URG: {exc}")
            self._port_spec = None
            self._emit("disconnected", str(exc), False)
            return
        label = VIRTUAL_URGS.get(world, f"Virtual URG-04LX — {world}")
        port_spec.update(port=str(self._virtual.path), odom_port=str(self._virtual.odom_path),
                         label=label)
        self._open_urg(port_spec)

    def _open_urg(self, port_spec: dict) -> None:
        """A URG on ``port``, and the robot's ``$ODO`` frames on ``odom_port`` when given.

        Without an odometry port the scans carry no pose, so the pose stage's
        ``auto`` resolves to ``match`` (docs/pose.md). A port that cannot be
        opened is said once and nothing is retried or recorded: it is not a
        lost cable.
        """
        from irmap_gui.core.sensors import load_sensor
        from irmap_gui.device.combine import ScanOdometryCombiner
        from irmap_gui.device.link import SerialLink
        from irmap_gui.device.scip_link import SCIP_BAUD, ScipLink

        port = str(port_spec["port"])
        odom_port = port_spec.get("odom_port") or None
        try:
            spec = load_sensor(port_spec.get("sensor") or "urg-04lx")
        except Exception as exc:
            self._emit("error_occurred", f"could not load the sensor profile for {port}: {exc}")
            self._port_spec = None
            self._emit("disconnected", str(exc), False)
            return
        if not getattr(self, "_spec_from_log", False):
            self._app_spec = self._spec
        if getattr(self, "_correction_before_urg", None) is None:
            self._correction_before_urg = self._settings.correction
        self._spec, self._spec_from_log = spec, True
        self._settings = replace(self._settings, correction="raw", r_max_cm=spec.r_max_cm)
        self._log_r_max = spec.r_max_cm  # undone for the next source that takes the app's sensor
        label = port_spec.get("label") or (
            f"URG on {port}" + (f", odometry on {odom_port}" if odom_port else ""))
        port_spec["label"] = label
        port_spec["odom_port"] = odom_port
        self._new_source(None)
        self._mode = "live"
        self._combiner = ScanOdometryCombiner(has_odometry=odom_port is not None)
        if self._record_on_connect:
            # before the links, so the scanner's set-up (PP, TM) is in the log: replay needs it
            self._start_recording(None, announce=False)
        inbox = self._inbox
        opening = odom_port
        try:
            if odom_port is not None:
                # the robot's serial settings, as for a robot port; the scanner has its own baud
                kw = {k: port_spec[k] for k in ("baud", "bytesize", "parity", "stopbits")
                      if k in port_spec}
                self._odo_link = SerialLink(odom_port, on_event=self._on_event,
                                            on_frames=lambda fr, t: inbox.append(("urg_odo", fr, t)),
                                            on_bytes=self._urg_bytes("odometry"),
                                            on_sent=self._urg_sent, **kw)
            opening = port
            self._link = ScipLink(port, int(port_spec.get("scanner_baud") or SCIP_BAUD),
                                  on_event=self._on_event, on_bytes=self._urg_bytes("scanner"),
                                  on_sent=self._urg_sent,
                                  on_scans=lambda sc, t: inbox.append(("urg_scans", sc, t)),
                                  on_replies=self._urg_replies)
        except Exception as exc:  # UserError from the link names the port and the fix
            text = str(exc)
            text = text if opening in text else f"could not open {opening}: {text}"
            self._emit("error_occurred", text)
            # a port that never opened is not a lost cable: nothing worth keeping was recorded
            self._discard_recording()
            self._close_link(text, user=False)
            self._mode = "idle"
            return
        self._link_up = True
        self._next_reconnect = None
        self._heard = False  # the robot's own commands never go to the scanner's port
        self._listen_until = None
        if self._recorder is not None:
            self._recorder.event("connected", port=port, reconnect=False)
        self._emit("connected", label)
        self._emit("sensor_in_use", spec, self._settings)
        if self._recorder is not None:
            self._announce_recording()

    def _urg_bytes(self, stream: str):
        """A reader thread's bytes to disk at once, as whole lines of their own port."""
        def on_bytes(data: bytes, host_t: float) -> None:
            self._rx_bytes += len(data)
            rec = self._recorder
            if rec is not None:
                try:
                    rec.rx(bytes(data), host_t, stream=stream)
                except (OSError, ValueError) as exc:
                    self._inbox.append(("ev", {"kind": "record_error", "reason": str(exc)}))
        return on_bytes

    def _urg_replies(self, replies: list, host_t: float) -> None:
        """Reader thread: a ``VV`` or ``PP`` reply tells the Device line what the scanner is."""
        if any(r.command in ("VV", "PP") and r.ok for r in replies):
            self._inbox.append(("urg_info", None, host_t))

    def _urg_identity(self) -> dict:
        """What the scanner said of itself (``VV``, ``PP``), as the Device line shows a robot's ``$ID``."""
        link = self._link
        version = dict(getattr(link, "version", None) or {})
        layout = link.layout  # PP's model; the URG-04LX's until PP has answered
        return {"model": layout.model or version.get("PROD", "URG"),
                "firmware": version.get("FIRM", "?"), "protocol": "SCIP 2.0",
                "n_beams": layout.n_beams, "scan_period_ms": round(layout.scan_period_s * 1000.0)}

    def _urg_sent(self, line: bytes, host_t: float) -> None:
        """The links send on their own (the scanner's set-up, the robot's START): logged as TX."""
        rec = self._recorder
        if rec is not None:
            try:
                rec.tx(bytes(line), host_t)
            except (OSError, ValueError) as exc:
                self._inbox.append(("ev", {"kind": "record_error", "reason": str(exc)}))

    @staticmethod
    def _recording_meta(port_spec: dict) -> dict | None:
        """The header of a URG recording, as ``irmap record --scip`` writes it (None: not a URG)."""
        if port_spec.get("kind") not in ("urg", "virtual_urg"):
            return None
        from irmap_gui.device.scip_link import SCIP_BAUD

        meta = {"port": str(port_spec.get("port", "")),
                "baud": int(port_spec.get("scanner_baud") or SCIP_BAUD),
                "app": "irmap-gui", "protocol": "scip2"}
        if port_spec.get("odom_port"):
            meta["odom_port"] = str(port_spec["odom_port"])
            meta["odom_baud"] = int(port_spec.get("baud") or 115200)
        if port_spec.get("world"):
            meta["world"] = str(port_spec["world"])
        return meta

    def _app_sensor_again(self) -> None:
        """A robot link maps with the app's own sensor, after a URG or a log that named another.

        The R_max taken from that scanner and the raw readings a URG forced
        are undone (a value the user set since stays), and the settings dock
        is told what the link maps with.
        """
        from irmap_gui.pipeline.sources import log_settings

        if getattr(self, "_spec_from_log", False):
            self._spec, self._spec_from_log = self._app_spec, False
        self._app_spec = self._spec
        self._settings, self._log_r_max = log_settings(self._settings, self._app_spec, self._spec,
                                                       False, getattr(self, "_log_r_max", None))
        before, self._correction_before_urg = getattr(self, "_correction_before_urg", None), None
        if before is not None and self._settings.correction == "raw":
            self._settings = replace(self._settings, correction=before)
        self._emit("sensor_in_use", self._spec, self._settings)

    def _urg_item(self, item) -> None:
        from irmap_gui.device.protocol import OdometryFrame

        if item[0] == "urg_info":
            if self._link is not None and hasattr(self._link, "layout"):
                self.identity = self._urg_identity()
                self._emit("identity_received", dict(self.identity))
            return
        comb = self._combiner
        if comb is None:
            return
        if item[0] == "urg_odo":
            odo = self._odo_link
            for f in item[1]:
                if isinstance(f, OdometryFrame):
                    comb.push_odometry(f, item[2])
            if odo is not None and not getattr(self, "_odo_started", False) and odo.heard_device:
                self._odo_started = True  # listened first: now it may be asked to stream
                try:
                    odo.send_command("START")
                except Exception as exc:
                    self._emit("error_occurred", f"could not send to the odometry port: {exc}")
        else:
            for s in item[1]:
                comb.push_scan(s)
        for scan in comb.pop_ready(item[2]):
            self._arrivals.append((scan.t_s, scan.host_t_s, scan.seq))
            self._emit("scan_received", scan)
            self._live_scan(scan)

    def _urg_reconnect(self) -> None:
        """After a pull the odometry port is opened again too (raises while it is still out)."""
        odo = self._odo_link
        if odo is not None and not odo.is_open:
            odo.reconnect()
            self._odo_started = False  # listen to the robot again before asking it to stream

    def _urg_quit(self) -> None:
        """Before the link closes: ``QT`` ends the stream (and a real URG's laser), as
        ``irmap record`` does; a scanner already gone is no news."""
        link = self._link
        if link is None or not hasattr(link, "layout") or not getattr(link, "is_open", False):
            return
        try:
            link.send_command("QT")
        except Exception:
            pass

    def _urg_close(self) -> None:
        """The odometry link goes with the scanner's; scans still waiting are mapped."""
        odo, self._odo_link = self._odo_link, None
        self._odo_started = False
        if odo is not None:
            try:
                odo.close()
            except Exception:
                pass
        comb, self._combiner = self._combiner, None
        if comb is not None:
            for scan in comb.flush():
                self._live_scan(scan)
