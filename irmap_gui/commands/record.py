"""``irmap record PORT -o LOG``: record everything a robot sends into an ``.irlog``.

Runs until Ctrl+C (or SIGTERM), until the device disconnects (with
``--reconnect``: waits for it to come back and goes on), until the log cannot
be written any more (a full disk, a file-size limit), or until ``--seconds``
/ ``--scans`` are reached, then prints a summary of what is in the log on
disk. Every line received, good or bad, is in the log with its host time, and
so are the commands sent. Nothing is sent to the port before a frame of the
protocol was heard from it. Exit status: 0 done, 2 bad input, 3 the device
was lost (or never spoke), 4 the log could not be written.
"""

from __future__ import annotations

import json
import re
import math
import signal
import sys
import threading
import time
from pathlib import Path

from irmap_gui.commands.outputs import OVERWRITE_HINT, add_overwrite_argument
from irmap_gui.commands.progress import Progress
from irmap_gui.core.spec import PB9_01
from irmap_gui.device import protocol
from irmap_gui.device.assembler import ScanAssembler
from irmap_gui.device.link import LISTEN_S, VIRTUAL_PREFIX, SerialLink, silent_port_message
from irmap_gui.errors import (
    EXIT_CANNOT_WRITE,
    EXIT_DEVICE_LOST,
    EXIT_OK,
    DeviceLost,
    UserError,
    os_error_message,
)


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "record",
        help="record a robot's serial stream into an .irlog file",
        description="Open a serial port (device path, pyserial URL such as socket://host:port, "
                    "or virtual:<world> for a built-in virtual robot), ask the robot to stream "
                    "and record every line received into a new .irlog file. Nothing is sent before "
                    "a frame of the protocol was heard from the port. Stops on Ctrl+C, when the "
                    "device disconnects, when the log cannot be written, or after --seconds / "
                    "--scans. Exit status: 0 done, 2 bad input, 3 device lost or silent, 4 the "
                    "log could not be written.",
    )
    p.add_argument("port", metavar="PORT", nargs="?",
                   help="serial port, pyserial URL, or virtual:lecture_room")
    p.add_argument("-o", "--output", metavar="LOG", help="the new .irlog file (required)")
    p.add_argument("--list-ports", action="store_true",
                   help="list the serial ports and virtual robots, then exit")
    p.add_argument("--baud", type=int, default=protocol.DEFAULT_BAUD,
                   help=f"baud rate (default {protocol.DEFAULT_BAUD}, 8N1)")
    p.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--scans", type=int, metavar="N", help="stop after N valid scans")
    p.add_argument("--rate", type=int, metavar="MS", help="ask for this scan period first (RATE)")
    p.add_argument("--no-start", action="store_true",
                   help="do not send IDENT and START (the device streams by itself); with --scip: "
                        "no set-up at all, the scanner is recorded as it streams")
    p.add_argument("--scip", action="store_true",
                   help="the scanner speaks SCIP 2.0 (a Hokuyo URG, or irmap simulate --sensor "
                        "urg-04lx): set it up (SCIP2.0, VV, PP, II, TM) and stream MD")
    p.add_argument("--odom-port", metavar="PORT2",
                   help="with --scip: also record the robot's odometry ($ODO frames) from this "
                        "port into the same log, so replay gives the scans poses")
    p.add_argument("--reconnect", action="store_true",
                   help="after a disconnect, wait for the device to come back at PORT and "
                        "go on recording into the same log")
    add_overwrite_argument(p, "LOG if it exists")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def _list_ports() -> int:
    from irmap_gui.device.link import list_ports

    for p in list_ports():
        print(f"{p.port:<28} {p.description}")
    return EXIT_OK


def _validate(args) -> Path:
    if not args.port:
        raise UserError("PORT is missing (irmap record --list-ports shows the ports)")
    if not args.output:
        raise UserError("-o LOG is missing: name the new .irlog file")
    if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
        raise UserError(f"--seconds must be a positive number, got {args.seconds}")
    if args.scans is not None and args.scans <= 0:
        raise UserError(f"--scans must be a positive number, got {args.scans}")
    if args.baud <= 0:
        raise UserError(f"--baud must be positive, got {args.baud}")
    if getattr(args, "odom_port", None) and not args.scip:
        raise UserError("--odom-port goes with --scip (a scanner without odometry of its own)")
    if args.scip and args.rate is not None:
        raise UserError("--rate is a command of the robot's own protocol; not with --scip")
    out = Path(args.output)
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise UserError(f"-o {out}: folder {out.parent} does not exist")
    if out.exists() and not args.overwrite:
        raise UserError(f"-o {out} already exists; {OVERWRITE_HINT}")
    if out.is_dir():
        raise UserError(f"-o {out} is a folder")
    return out


def run(args) -> int:
    from irmap_gui.store.recorder import Recorder

    if args.list_ports:
        return _list_ports()
    out = _validate(args)
    port = args.port

    wake = threading.Event()  # set whenever the main loop has something to look at
    state = {"scans": 0, "stop": None, "lost": None, "reconnects": 0, "recorder": None,
             "write_error": None}

    def stop(reason: str) -> None:
        state["stop"] = state["stop"] or reason
        wake.set()

    def cannot_write(exc: Exception) -> None:
        """The log cannot be written any more: stop recording now, and the run with it."""
        if state["write_error"] is None:
            state["write_error"] = exc
        state["recorder"] = None
        stop("the log cannot be written")

    checker = ScanAssembler(PB9_01)  # only to check the device's identity against the PB9-01

    def on_frames(frames, host_t):
        for f in frames:
            if isinstance(f, protocol.IdentityFrame) and f != checker.identity:
                checker.push(f)
                for msg in checker.problems:
                    print(f"\nirmap record: warning: {msg}", file=sys.stderr)
        n = sum(1 for f in frames if isinstance(f, protocol.ScanFrame))
        if n:
            state["scans"] += n
            if args.scans is not None and state["scans"] >= args.scans:
                stop(f"{args.scans} scans recorded")

    def on_scip_scans(scans, host_t):
        state["scans"] += len(scans)
        if args.scans is not None and state["scans"] >= args.scans:
            stop(f"{args.scans} scans recorded")

    def on_bytes(data, host_t, stream=None):
        rec = state["recorder"]
        if rec is None:
            return
        try:
            # to disk before anything else may fail; two ports share the log as two
            # streams of the recorder, each line whole (the app records a URG the same way)
            rec.rx(data, host_t, stream=stream)
        except (OSError, ValueError) as exc:
            cannot_write(exc)

    def on_sent(line, host_t):
        rec = state["recorder"]
        if rec is not None:
            try:
                rec.tx(line, host_t)
            except (OSError, ValueError) as exc:
                cannot_write(exc)

    def on_event(ev):
        rec = state["recorder"]
        if args.odom_port and ev.kind == "disconnected" and rec is not None:
            try:
                rec.end_of_reception(ev.host_t_s,
                                     stream="odometry" if ev.port == args.odom_port else "scanner")
            except (OSError, ValueError) as exc:
                cannot_write(exc)
        if args.odom_port and ev.port == args.odom_port:
            if ev.kind == "disconnected" and not args.quiet:
                print(f"\nirmap record: odometry port lost: {ev.reason}", file=sys.stderr)
            return  # the scanner's port decides when the recording ends
        if rec is not None and ev.kind in ("connected", "disconnected"):
            try:
                rec.link_event(ev, baud=args.baud)
            except (OSError, ValueError) as exc:
                cannot_write(exc)  # the event itself is still handled below
        if ev.kind == "disconnected":
            state["lost"] = ev.reason
            wake.set()
        elif ev.kind in ("silent", "alive", "error") and not args.quiet:
            print(f"\nirmap record: {ev.kind}: {ev.reason}", file=sys.stderr)

    def on_sigterm(signum, frame):  # a service manager or `timeout` asks to stop: stop cleanly
        stop("stopped by SIGTERM")

    old_sigterm = None
    if threading.current_thread() is threading.main_thread():
        old_sigterm = signal.signal(signal.SIGTERM, on_sigterm)

    def start_streaming(link) -> None:
        """Listen first, then ask the device to stream (docs/protocol.md)."""
        if args.scip:
            return  # the SCIP link sets the scanner up and starts MD itself
        sends = args.rate is not None or not args.no_start
        if not sends:
            return
        if not link.wait_for_device(LISTEN_S):
            if state["stop"] is None and state["lost"] is None:
                raise DeviceLost(silent_port_message(args.port, LISTEN_S))
            return
        if not args.no_start:
            link.send_command("IDENT")
        if args.rate is not None:
            link.send_command("RATE", args.rate)
        if not args.no_start:
            link.send_command("START")

    meta = {"port": args.port, "baud": args.baud, "source": "irmap record"}
    if args.scip:
        meta["protocol"] = "scip2"
        if args.odom_port:
            meta["odom_port"] = args.odom_port
    if port.startswith(VIRTUAL_PREFIX):
        meta["world"] = port[len(VIRTUAL_PREFIX):]
    writer = None
    link = None
    odom_link = None
    interrupted = False
    silent = None
    lost_reason = None
    t0 = time.monotonic()
    deadline = None if args.seconds is None else t0 + args.seconds
    try:
        writer = Recorder(out, meta=meta, marker=False, overwrite=args.overwrite,
                          fsync_every=200, make_folder=False)
        state["recorder"] = writer
        try:
            if args.scip:
                from irmap_gui.device.scip_link import ScipLink

                link = ScipLink(port, args.baud, on_event=on_event, on_sent=on_sent,
                                on_scans=on_scip_scans, setup=not args.no_start,
                                on_bytes=(lambda d, t: on_bytes(d, t, "scanner"))
                                if args.odom_port else on_bytes)
            else:
                link = SerialLink(port, args.baud, on_bytes=on_bytes, on_frames=on_frames,
                                  on_event=on_event, on_sent=on_sent)
            if args.odom_port:
                odom_link = SerialLink(args.odom_port, protocol.DEFAULT_BAUD, on_event=on_event,
                                       on_sent=on_sent,
                                       on_bytes=lambda d, t: on_bytes(d, t, "odometry"))
                # listen first (docs/protocol.md): START only to a robot heard on the port
                if not args.no_start:
                    # listen first (docs/protocol.md): the robot streams its odometry on its own
                    if not odom_link.wait_for_device(LISTEN_S):
                        raise DeviceLost(silent_port_message(args.odom_port, LISTEN_S))
                    odom_link.send_command("START")
        except UserError:
            if link is not None:
                link.close()
            writer.close()
            out.unlink(missing_ok=True)  # nothing was recorded: leave no empty log behind
            writer = None
            raise
        try:
            start_streaming(link)
        except DeviceLost as exc:
            silent = exc
            stop("the device sent no frame")
        status = _Status(args, t0)
        try:
            while state["stop"] is None:
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    stop(f"{args.seconds:g} s recorded")
                    break
                wake.wait(0.2 if deadline is None else max(0.0, min(0.2, deadline - now)))
                wake.clear()
                status.show(state, link)
                if state["lost"] is not None and state["stop"] is None:
                    if not args.reconnect:
                        stop(state["lost"])
                        break
                    try:  # the device may come back at the same path: keep trying
                        link.reconnect()
                    except UserError:
                        continue  # not back yet; try again on the next turn
                    state["lost"] = None
                    state["reconnects"] += 1
                    if not args.quiet:
                        print(f"\nirmap record: reconnected to {args.port}", file=sys.stderr)
                    try:
                        start_streaming(link)
                    except DeviceLost as exc:  # something else answers at that path now
                        silent = exc
                        stop("the device sent no frame after reconnecting")
        except KeyboardInterrupt:
            interrupted = True
            stop("stopped by Ctrl+C")
        lost_reason = state["lost"]  # before our own close says "closed by the host"
        status.close()
    finally:
        if link is not None:
            if link.is_open and link.heard_device and not args.no_start:
                try:
                    link.send_command("QT" if args.scip else "STOP")
                except UserError:
                    pass  # the device went away meanwhile: nothing to stop
            link.close()
        if odom_link is not None:
            odom_link.close()
        if writer is not None:
            try:
                writer.close()
            except (OSError, ValueError) as exc:
                if state["write_error"] is None:
                    state["write_error"] = exc
        if old_sigterm is not None:
            signal.signal(signal.SIGTERM, old_sigterm)

    seconds = time.monotonic() - t0
    stats = link.decoder.stats
    disk = on_disk(out)
    lost = lost_reason is not None or silent is not None
    summary = {
        "log": str(out),
        "port": args.port,
        "scans": stats.scans if args.scip else stats.frames.get("SCAN", 0),
        "frames": {"replies": stats.replies} if args.scip else dict(sorted(stats.frames.items())),
        "bad_frames": stats.bad_frames,
        "bad_frames_by_reason": dict(sorted(stats.rejected.items())),
        "bytes": link.bytes_received,
        "records": disk["records"],
        "on_disk": disk,
        "seconds": seconds,
        "stopped": state["stop"] or "stopped",
        "interrupted": interrupted,
        "reconnects": state["reconnects"],
        "device_lost": lost,
        "write_error": None,
    }
    if args.scip:
        summary["protocol"] = "scip2"
        summary["sensor"] = link.layout.model
    if odom_link is not None:
        summary["odom_port"] = args.odom_port
        summary["odometry_frames"] = odom_link.decoder.stats.frames.get("ODO", 0)
    code = EXIT_OK
    if state["write_error"] is not None:
        exc = state["write_error"]
        why = os_error_message(exc, out) if isinstance(exc, OSError) else f"{out}: {exc}"
        summary["write_error"] = why
        print(f"\nirmap record: error: recording stopped: cannot write the log: {why}",
              file=sys.stderr)
        code = EXIT_CANNOT_WRITE  # whatever the errno: the recording could not go on
    elif silent is not None:
        print(f"irmap record: error: {silent}", file=sys.stderr)
        code = EXIT_DEVICE_LOST
    elif lost_reason is not None:
        print(f"irmap record: error: {lost_reason}"
              + (" and it did not come back" if args.reconnect else ""), file=sys.stderr)
        code = EXIT_DEVICE_LOST
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        reasons = ", ".join(f"{k} {v}" for k, v in summary["bad_frames_by_reason"].items())
        torn = f", last line torn ({disk['torn_bytes']} bytes)" if disk["torn_bytes"] else ""
        print(f"recorded:   {out} ({disk['records']} records, {disk['bytes']} bytes on disk{torn})")
        print(f"scans:      {summary['scans']} received in {seconds:.1f} s, "
              f"{disk['scans']} in the log")
        print(f"bad frames: {summary['bad_frames']}" + (f" ({reasons})" if reasons else ""))
        print(f"stopped:    {summary['stopped']}")
    return code


_SCIP_SCAN = re.compile(rb" RX (?:M[DS]\d{13}[^\n]*\\n\n\S+ RX 99|G[DS]\d{10}[^\n]*\\n\n\S+ RX 00)")


def on_disk(path: Path) -> dict:
    """What the log really holds: whole records, the SCAN lines among them, a torn tail.

    Counted from the file's bytes (a record is a line; a received SCAN is a
    line ``<time> RX $SCAN,...``), so it is what a reader will find, fast
    enough to say at once however large the log.
    """
    records = scans = size = 0
    torn = 0
    try:
        with open(path, "rb") as f:
            tail = prev = b""
            while True:
                chunk = f.read(1 << 20)
                if not chunk:
                    break
                size += len(chunk)
                block = tail + chunk
                cut = block.rfind(b"\n") + 1
                whole, tail = block[:cut], block[cut:]
                records += whole.count(b"\n")
                scans += whole.count(b" RX $SCAN,")
                # SCIP 2.0: a scan is a reply whose status line says data follow
                # (99 after MD/MS, 00 after GD/GS); the echo is the line before it
                for m in _SCIP_SCAN.finditer(prev + whole):
                    scans += 1
                last = whole.rfind(b"\n", 0, len(whole) - 1) + 1 if whole else 0
                prev = whole[last:] if whole else prev
            torn = len(tail)
    except OSError:
        pass
    return {"bytes": size, "records": max(records - 1, 0),  # the header is no record
            "scans": scans, "torn_bytes": torn}


class _Status:
    """Progress on stderr: a bar for --scans / --seconds, else a status line."""

    def __init__(self, args, t0: float):
        self.args = args
        self.t0 = t0
        self.bar = None
        self.last = 0.0
        if args.quiet:
            return
        if args.scans is not None:
            self.bar = Progress(args.scans, "recording scans")
        elif args.seconds is not None:
            self.bar = Progress(int(math.ceil(args.seconds * 10)), "recording (0.1 s)")

    def show(self, state: dict, link) -> None:
        if self.args.quiet:
            return
        elapsed = time.monotonic() - self.t0
        if self.bar is not None:
            self.bar.update(state["scans"] if self.args.scans is not None else int(elapsed * 10))
            return
        if elapsed - self.last < 0.5:
            return
        self.last = elapsed
        where = "waiting for the device" if state["lost"] else "recording"
        sys.stderr.write(f"\r{where}: {state['scans']} scans, {link.decoder.stats.bad_frames} bad "
                         f"frames, {elapsed:.0f} s (Ctrl+C to stop)  ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        elif not self.args.quiet and self.last:
            sys.stderr.write("\n")
