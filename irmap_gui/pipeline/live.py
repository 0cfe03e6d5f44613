"""The pipeline's live side: the link (a serial port or the virtual robot), reconnecting, driving, recording.

Threads: the link's reader thread calls :meth:`LiveLink._on_bytes`, which
writes the bytes to the log at once (so they are on disk as they arrive), and
queues frames and link events in an inbox; everything else runs in the
pipeline's thread (:meth:`LiveLink._drain_inbox`, from ``pump``).

:class:`LiveLink` is a part of :class:`~irmap_gui.pipeline.pipeline.Pipeline`
(its live half, kept in its own module); it relies on the pipeline's
``_emit``, ``_now``, ``_mode``, ``_source`` and ``_target``.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import replace
from pathlib import Path

from irmap_gui.pipeline import stats as st
from irmap_gui.pipeline.live_urg import UrgLive
from irmap_gui.pipeline.sources import start_virtual_robot
from irmap_gui.store.recorder import Recorder, new_recording_path


class LiveLink(UrgLive):
    """Link, reconnect, drive and record: the live half of the pipeline."""

    #: a device frame was heard since the link came up: commands may go out
    _heard = False
    #: clock time until which a new link is listened to before it is given up (or None)
    _listen_until = None

    # -- the link's reader thread ----------------------------------------
    def _on_bytes(self, data: bytes, host_t: float | None = None) -> None:
        """Link reader thread: the bytes go to disk at once, before framing."""
        host_t = time.time() if host_t is None else host_t
        self._rx_bytes += len(data)
        rec = self._recorder
        if rec is not None:
            try:
                rec.rx(bytes(data), host_t)
            except (OSError, ValueError) as exc:
                self._inbox.append(("ev", {"kind": "record_error", "reason": str(exc)}))

    def _on_frames(self, frames: list, host_t: float) -> None:
        """Link reader thread: decoded frames go to the pipeline's thread."""
        self._inbox.append(("frames", list(frames), host_t))

    def _on_event(self, event) -> None:
        """Link reader thread: events go to the pipeline's thread."""
        self._inbox.append(("ev", event))

    # -- the pipeline's thread -------------------------------------------
    def _drain_inbox(self) -> None:
        while self._inbox:
            item = self._inbox.popleft()
            if item[0] == "frames":
                self._feed(item[1], item[2])
            elif item[0] == "ev":
                self._on_link_event(item[1])
            else:
                self._urg_item(item)
        if self._listen_until is not None and self._now() >= self._listen_until:
            self._silent_port()

    def _drain_inbox_frames(self) -> None:
        """Take the frames that arrived before the link went (events wait their turn)."""
        keep = []
        while self._inbox:
            item = self._inbox.popleft()
            if item[0] == "frames":
                self._feed(item[1], item[2])
            elif item[0] in ("urg_scans", "urg_odo"):
                self._urg_item(item)
            else:
                keep.append(item)
        self._inbox.extendleft(reversed(keep))

    def _feed(self, frames: list, host_t: float) -> None:
        from irmap_gui.device.protocol import IdentityFrame

        if self._assembler is None:
            return
        if not self._heard and self._link_up:
            self._heard_from(frames)
        for frame in frames:
            self._frames += 1
            if isinstance(frame, IdentityFrame):
                self.identity = st.frame_dict(frame)
                self._emit("identity_received", dict(self.identity))
            for scan in self._assembler.push(frame, host_t):
                if not math.isfinite(scan.host_t_s):
                    scan = replace(scan, host_t_s=host_t)
                self._arrivals.append((scan.t_s, scan.host_t_s, scan.seq))
                self._emit("scan_received", scan)
                self._live_scan(scan)

    def _live_scan(self, scan) -> None:
        if self._mode == "live":
            self._source.append(scan)
            self._target = len(self._source)

    def _flush_assembler(self) -> None:
        if self._assembler is None:
            return
        for scan in self._assembler.flush_scans():
            self._live_scan(scan)

    def _on_link_event(self, event) -> None:
        kind, reason = st.event_kind(event)
        if kind == "record_error":
            self._emit("error_occurred", f"recording stopped: {reason}")
            self._stop_recording()
        elif kind == "disconnected":
            self._lost_link(reason or "the device went away")
        elif kind == "connected":
            pass  # connections are announced here once open() returned
        elif kind == "silent":
            self._emit("message_logged", "warning",
                       f"the device is silent: {reason or 'no valid frame for 3 scan periods'}")
        elif kind == "error":
            self._emit("error_occurred", reason or "serial link error")

    # -- opening and closing ---------------------------------------------
    def open_port(self, port_spec: dict) -> None:
        """Connect to a serial port or start a virtual robot (``kind: "virtual"``) and connect to it."""
        self._close_link("switching port", user=True)
        self._stop_recording()
        self._leave_replay()
        self._port_spec = dict(port_spec)
        if port_spec.get("kind") == "virtual_urg":
            self._open_virtual_urg(self._port_spec)
            return
        if port_spec.get("kind") == "urg":
            self._open_urg(self._port_spec)
            return
        self._app_sensor_again()
        try:
            if port_spec.get("kind") == "virtual":
                world = port_spec.get("world", "lecture_room")
                self._virtual, label = start_virtual_robot(
                    world, seed=int(port_spec.get("seed", 0)),
                    speed=float(port_spec.get("speed", self._virtual_speed)), start=self._start_virtual,
                    odom_scale=float(port_spec.get("odom_scale", 0.0)),
                    odom_drift=float(port_spec.get("odom_drift", 0.0)))
                self._port_spec["port"] = str(self._virtual.path)
                self._port_spec["label"] = label
        except Exception as exc:  # the simulator failed to start: say so, keep running
            self._emit("error_occurred", f"could not start the virtual robot: {exc}")
            self._port_spec = None
            self._emit("disconnected", str(exc), False)
            return
        self._new_source(None)
        self._mode = "live"
        if self._record_on_connect:
            # before the link, so its first bytes are on disk; announced once it is up
            self._start_recording(None, announce=False)
        failure = self._open_link()
        if failure is not None:
            # a port that never opened is not a lost cable: no retrying, and
            # the log made for it holds nothing worth keeping
            self._discard_recording()
            self._close_link(failure, user=False)
            self._mode = "idle"
        elif self._recorder is not None:
            self._announce_recording()

    def close_port(self) -> None:
        self._close_link("disconnected by the user", user=True)
        self._stop_recording()

    def set_auto_reconnect(self, on: bool) -> None:
        self._auto_reconnect = bool(on)
        if not on and self._next_reconnect is not None:
            self._next_reconnect = None
            self._end_live()

    def set_record_on_connect(self, on: bool) -> None:
        self._record_on_connect = bool(on)

    def list_ports(self) -> None:
        lister = self._port_lister
        try:
            if lister is None:
                from irmap_gui.device.link import list_ports as lister
            ports = [st.port_dict(p) for p in lister()]
        except Exception as exc:
            msg = f"could not list serial ports: {exc}"
            if msg != self._list_error:  # once, not every rescan
                self._emit("error_occurred", msg)
            self._list_error = msg
            ports = []
        else:
            self._list_error = None
        self._emit("ports_listed", [p for p in ports if p is not None])

    def _new_link(self, spec: dict):
        """Open the port of ``spec`` (raises the link's clear error when it cannot)."""
        factory = self._link_factory
        if factory is None:
            from irmap_gui.device.link import SerialLink as factory
        kw = {k: spec[k] for k in ("baud", "bytesize", "parity", "stopbits") if k in spec}
        return factory(spec["port"], on_bytes=self._on_bytes, on_event=self._on_event,
                       on_frames=self._on_frames, scan_period_s=self._spec.scan_period_s,
                       sensor=self._spec, **kw)

    def _open_link(self) -> str | None:
        """Open the link of the port spec; None when it is up, else why it is not."""
        from irmap_gui.device.assembler import ScanAssembler

        spec = self._port_spec
        if spec is None:
            return "no port given"
        self._assembler = ScanAssembler(self._spec)
        try:
            link = self._new_link(spec)
        except Exception as exc:  # UserError from the link names the port and the fix
            self._link = None
            self._link_up = False
            text = str(exc)
            text = text if spec["port"] in text else f"could not open {spec['port']}: {text}"
            self._emit("error_occurred", text)
            return text
        self._link = link
        self._up(spec, reconnect=False)
        return None

    def _up(self, spec: dict, reconnect: bool) -> None:
        self._link_up = True
        self._next_reconnect = None
        label = spec.get("label") or spec["port"]
        if self._recorder is not None:
            self._recorder.event("connected", port=spec["port"], reconnect=reconnect)
        self._emit("connected", label)
        if spec.get("kind") in ("urg", "virtual_urg"):
            # a SCIP scanner speaks only when asked: its link sets it up itself; and
            # it cannot be driven (the robot's commands never go to the scanner's port)
            return
        self._emit("drive_state_changed", True)
        # listen first (docs/protocol.md): the path may lead to another program's
        # terminal; commands go once a frame of ours is heard (_heard_from)
        from irmap_gui.device.link import LISTEN_S

        self._heard = False
        self._listen_until = self._now() + LISTEN_S

    def _heard_from(self, frames: list) -> None:
        """The first device frame of a new link: now it may be asked who it is and to stream."""
        from irmap_gui.device.link import DEVICE_FRAMES

        if not any(isinstance(f, DEVICE_FRAMES) for f in frames):
            return
        self._heard = True
        self._listen_until = None
        try:
            # ask who it is (a device that was already streaming sent $ID before
            # we listened) and make sure it streams
            self._send(st.command_line("IDENT"))
            self._send(st.command_line("START"))
        except Exception as exc:
            port = (self._port_spec or {}).get("port", "the port")
            self._emit("error_occurred", f"could not send to {port}: {exc}")

    def _silent_port(self) -> None:
        """A new link sent nothing of ours in the listen window: give it up, sending nothing."""
        from irmap_gui.device.link import LISTEN_S, silent_port_message

        self._listen_until = None
        port = (self._port_spec or {}).get("port", "the port")
        self._emit("error_occurred", silent_port_message(port, LISTEN_S))
        self._close_link("the port sent no frame of the irmap protocol", user=False)
        self._stop_recording()

    def _lost_link(self, reason: str) -> None:
        if not self._link_up:
            return
        self._link_up = False
        self._listen_until = None
        self._heard = False
        self._drain_inbox_frames()
        self._flush_assembler()
        if self._recorder is not None:
            self._recorder.end_of_reception()
            self._recorder.event("disconnected", reason=reason)
        self._emit("drive_state_changed", False)
        self._emit("disconnected", reason, False)
        if self._auto_reconnect and self._port_spec is not None:
            self._schedule_reconnect()
        else:
            self._end_live()

    def _schedule_reconnect(self) -> None:
        self._next_reconnect = self._now() + self._reconnect_interval_s
        self._emit("reconnecting", self._port_spec.get("label") or self._port_spec["port"])

    def _try_reconnect(self) -> None:
        from irmap_gui.device.assembler import ScanAssembler

        self._next_reconnect = None
        spec = self._port_spec
        if spec is None:
            return
        if "://" not in spec["port"] and not os.path.exists(spec["port"]):
            self._next_reconnect = self._now() + self._reconnect_interval_s
            return
        # failures while retrying are expected (the cable is still out): stay quiet
        try:
            if self._link is not None and hasattr(self._link, "reconnect"):
                self._link.reconnect()
            else:
                self._link = self._new_link(spec)
            if spec.get("kind") in ("urg", "virtual_urg"):
                self._urg_reconnect()
        except Exception:
            self._next_reconnect = self._now() + self._reconnect_interval_s
            return
        self._assembler = ScanAssembler(self._spec)
        self._up(spec, reconnect=True)

    def _drop_link_object(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            try:
                link.close()
            except Exception:
                pass

    def _stop_virtual(self) -> None:
        v, self._virtual = self._virtual, None
        if v is not None:
            try:
                v.stop()
            except Exception:
                pass

    def _close_link(self, reason: str, user: bool) -> None:
        was_up = self._link_up
        self._next_reconnect = None
        self._listen_until = None
        self._link_up = False
        if self._link is not None and was_up:
            try:
                self._send(st.halt_line())
            except Exception:
                pass
            self._urg_quit()
        self._drop_link_object()  # joins the reader: nothing more arrives
        self._drain_inbox_frames()
        self._flush_assembler()
        self._urg_close()
        self._stop_virtual()
        spec, self._port_spec = self._port_spec, None
        if spec is not None:
            if self._recorder is not None:
                self._recorder.event("disconnected", reason=reason)
            self._emit("drive_state_changed", False)
            self._emit("disconnected", reason, user)
            self._end_live()

    # -- driving ---------------------------------------------------------
    def _send(self, line: bytes) -> None:
        link = self._link
        if link is None or not self._link_up or not self._heard:
            return  # nothing goes to a port before it was heard (docs/protocol.md)
        link.send_command(line)
        if self._recorder is not None:
            self._recorder.tx(line, time.time())

    def drive(self, v_cm_s: float, omega_rad_s: float) -> None:
        """Drive the robot: forward speed (cm/s) and turn rate (rad/s)."""
        from irmap_gui.device import protocol

        if not (math.isfinite(v_cm_s) and math.isfinite(omega_rad_s)):
            return
        try:
            self._send(protocol.cmd_drive(int(round(v_cm_s * 10.0)),
                                          int(round(math.degrees(omega_rad_s) * 1000.0))))
        except Exception as exc:
            self._emit("error_occurred", f"drive command failed: {exc}")

    def halt(self) -> None:
        try:
            self._send(st.halt_line())
        except Exception as exc:
            self._emit("error_occurred", f"stop command failed: {exc}")

    def resume_tour(self) -> None:
        """The virtual robot drives its world's path again (after a HALT or driving by hand)."""
        robot = getattr(self._virtual, "robot", None)
        if robot is None or not self._link_up:
            self._emit("error_occurred", "no virtual robot is connected: there is no tour to resume")
            return
        if robot.mode == "done":
            self._emit("message_logged", "info", "the tour is over: the robot is at the end of its path")
            return
        robot.mode = "path"  # one attribute, read by its runner each step
        self._emit("message_logged", "info", "the tour goes on")

    # -- recording -------------------------------------------------------
    def start_recording(self, path=None) -> None:
        """Record the live link into ``path`` (a new file in the recordings folder when None)."""
        if self._mode != "live":
            self._emit("error_occurred", "recording needs a connected device")
            self._emit("recording_changed", False, "")
            return
        self._start_recording(path)

    def _start_recording(self, path, announce: bool = True) -> None:
        if self._recorder is not None:
            return
        try:
            path = Path(path) if path else new_recording_path(self._recordings_dir)
            port = (self._port_spec or {}).get("port", "")
            self._recorder = Recorder(path, port=port,
                                      meta=self._recording_meta(self._port_spec or {}))
            if self.identity is not None:
                self._recorder.event("note", text="identity: " + json.dumps(self.identity))
        except OSError as exc:
            self._recorder = None
            self._emit("error_occurred", f"could not start recording: {exc}")
            self._emit("recording_changed", False, "")
            return
        if announce:
            self._announce_recording()

    def _announce_recording(self) -> None:
        path = self._recorder.path
        self._emit("recording_changed", True, str(path))
        self._emit("message_logged", "info", f"Recording to {path}")

    def stop_recording(self) -> None:
        self._stop_recording()

    def _stop_recording(self) -> None:
        rec, self._recorder = self._recorder, None
        if rec is None:
            return
        try:
            rec.close()
        except OSError as exc:
            self._emit("error_occurred", f"closing the recording {rec.path} failed: {exc}")
        self._last_recording = rec.path
        self._emit("recording_changed", False, str(rec.path))
        self._emit("message_logged", "info", f"recording saved: {rec.path}")

    def _discard_recording(self) -> None:
        """Close and delete the recording: it was made for a link that never came up."""
        rec, self._recorder = self._recorder, None
        if rec is None:
            return
        try:
            rec.close()
            rec.path.unlink(missing_ok=True)
        except OSError:
            pass  # a header-only log left behind is harmless; the port error is the news

    def record_event(self, name: str, fields=None) -> None:
        """A host event (calibration stations, notes) into the recording."""
        if self._recorder is None:
            return
        try:
            self._recorder.event(str(name), **dict(fields or {}))
        except (OSError, ValueError, TypeError) as exc:
            self._emit("error_occurred", f"could not write the event {name} to the recording: {exc}")

    def set_recordings_dir(self, path) -> None:
        self._recordings_folder = Path(path)
