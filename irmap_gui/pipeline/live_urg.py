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

A part of :class:`~irmap_gui.pipeline.live.LiveLink`; both links' reader
threads only queue into the pipeline's inbox.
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
        from irmap_gui.device.scip_link import ScipLink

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
        self._spec, self._spec_from_log = spec, True
        self._settings = replace(self._settings, correction="raw", r_max_cm=spec.r_max_cm)
        label = port_spec.get("label") or (
            f"URG on {port}" + (f", odometry on {odom_port}" if odom_port else ""))
        port_spec["label"] = label
        port_spec["odom_port"] = odom_port
        self._new_source(None)
        self._mode = "live"
        self._combiner = ScanOdometryCombiner(has_odometry=odom_port is not None)
        inbox = self._inbox
        opening = odom_port
        try:
            if odom_port is not None:
                # the robot's serial settings, as for a robot port; the scanner keeps SCIP's own
                kw = {k: port_spec[k] for k in ("baud", "bytesize", "parity", "stopbits")
                      if k in port_spec}
                self._odo_link = SerialLink(odom_port, on_event=self._on_event,
                                            on_frames=lambda fr, t: inbox.append(("urg_odo", fr, t)),
                                            **kw)
            opening = port
            self._link = ScipLink(port, on_event=self._on_event,
                                  on_scans=lambda sc, t: inbox.append(("urg_scans", sc, t)))
        except Exception as exc:  # UserError from the link names the port and the fix
            text = str(exc)
            text = text if opening in text else f"could not open {opening}: {text}"
            self._emit("error_occurred", text)
            self._close_link(text, user=False)
            self._mode = "idle"
            return
        self._link_up = True
        self._next_reconnect = None
        self._heard = False  # the robot's own commands never go to the scanner's port
        self._listen_until = None
        self._emit("connected", label)

    def _urg_item(self, item) -> None:
        from irmap_gui.device.protocol import OdometryFrame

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
