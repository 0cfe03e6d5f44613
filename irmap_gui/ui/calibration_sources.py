"""Where the calibration wizard's scans come from.

A :class:`CalibrationSource` delivers :class:`~irmap_gui.core.scan.Scan`
objects to the wizard through a queued Qt signal and records the run's host
events (``calibration_begin``, ``station_begin``, ``station_end``,
``calibration_end``; see ``docs/architecture.md``) in the same log as the
scans, so that the recording alone is enough to redo the calibration
offline (``irmap calibrate``).

* :class:`VirtualRigSource`: the ``calibration_rig`` world on an in-process
  :class:`~irmap_gui.device.simulator.VirtualRobot`, run by a worker thread
  as fast as the computer allows (or paced). It moves the plate itself
  (``$CMD,PLATE,<mm>``) and writes its own ``.irlog``.
* :class:`LinkSource`: the main window's live connection. The user places
  the plate; scans come from the main window's worker and events go to its
  recording.

The GUI thread never waits on either: commands to the rig go through a queue
its thread drains, and everything comes back as signals.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from pathlib import Path

from PySide6.QtCore import QObject, Signal, Slot

from irmap_gui.core.scan import Scan
from irmap_gui.device import protocol


#: Scan period an unpaced virtual rig asks for (the virtual scanner's shortest).
FAST_SCAN_PERIOD_MS = 20


class CalibrationSource(QObject):
    """A scanner in front of a calibration plate (base class).

    Signals
    -------
    scan_received(object, int)
        A :class:`~irmap_gui.core.scan.Scan` arrived, with the number of the
        station take it belongs to: takes count the :meth:`station_begin`
        calls from 1, 0 before the first. A scan still in flight from a take
        the wizard already ended (a retake) carries the old number, so it
        cannot leak into the next take.
    plate_placed(float)
        The source moved the plate itself and it now stands at this true
        distance (cm). Only sources with ``moves_plate``.
    failed(str)
        The source cannot go on (log not writable, device refused a
        command, link lost); the text says what and where.
    """

    scan_received = Signal(object, int)
    plate_placed = Signal(float)
    failed = Signal(str)

    #: True when the source sets the plate's distance itself (no user needed).
    moves_plate = False
    #: One line naming the source, shown in the wizard.
    description = ""

    @property
    def log_path(self) -> str | None:
        """The recording this run goes into, when known."""
        return None

    def begin(self, plan: dict) -> None:
        """A run starts: record ``calibration_begin`` with the plan (a dict)."""
        raise NotImplementedError

    def place_plate(self, true_cm: float) -> None:
        """Move the plate to ``true_cm`` (sources with ``moves_plate``)."""

    def station_begin(self, index: int, true_cm: float, n_scans: int) -> None:
        """Record ``station_begin``; the next ``n_scans`` scans belong to it."""
        raise NotImplementedError

    def station_end(self, index: int, accepted: bool) -> None:
        """Record ``station_end`` (``accepted`` False for a retake or a skip)."""
        raise NotImplementedError

    def note(self, text: str) -> None:
        """Record a ``note`` event (e.g. why a run ended early)."""

    def end(self) -> None:
        """Record ``calibration_end``; the run is over."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the source; never blocks. Safe to call twice."""


# --------------------------------------------------------------------------
# the virtual rig


class VirtualRigSource(CalibrationSource):
    """The virtual calibration rig, run by a worker thread.

    The robot of the ``calibration_rig`` world stands still facing a plate.
    For each station the thread sends ``$CMD,PLATE,<mm>``, waits for the
    ``$ACK``, then streams exactly ``n_scans`` scans (``$CMD,START`` …
    ``$CMD,STOP``). Every byte in both directions and every host event goes
    to a new ``.irlog`` at ``log_path``, in the order it happened.

    Parameters
    ----------
    log_path : path-like
        The recording to create (refused if it exists).
    seed : int
        Seed of the virtual scanner's noise.
    world : str or World
        The rig's world (``calibration_rig``).
    time_factor : float or None
        None runs as fast as the computer allows; 1.0 is real time.
    scan_period_ms : int or None
        Scan period the rig asks for (``$CMD,RATE``). None keeps the
        device's own 160 ms. By default an unpaced rig asks for the virtual
        scanner's shortest period, 20 ms: the readings are the same, and the
        simulation does an eighth of the physics steps and odometry frames
        per scan, so a full 30 x 200 run takes seconds, not tens of seconds.
    robot_factory : callable ``(world, seed) -> VirtualRobot``, optional
        Builds the device (tests pass a robot with another nonlinearity).
    """

    moves_plate = True

    def __init__(self, log_path, *, seed: int = 0, world="calibration_rig",
                 time_factor: float | None = None, scan_period_ms: int | None = -1,
                 robot_factory=None, parent=None):
        super().__init__(parent)
        self._log_path = Path(log_path)
        self.seed = int(seed)
        self.world = world
        self.time_factor = time_factor
        if scan_period_ms == -1:
            scan_period_ms = None if time_factor else FAST_SCAN_PERIOD_MS
        self.scan_period_ms = scan_period_ms
        self._robot_factory = robot_factory
        self.description = (f"virtual calibration rig (seed {self.seed}); "
                            f"recording to {self._log_path}")
        self._commands: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        # the newest take the GUI ended; the thread stops streaming it early
        self._ended_take = 0
        self._takes = 0
        self._thread: threading.Thread | None = None

    @property
    def log_path(self) -> str:
        return str(self._log_path)

    # -- commands from the GUI thread (never block) --------------------------
    def begin(self, plan: dict) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="irmap-calibration-rig",
                                            daemon=True)
            self._thread.start()
        self._commands.put(("begin", dict(plan)))

    def place_plate(self, true_cm: float) -> None:
        self._commands.put(("plate", float(true_cm)))

    def station_begin(self, index: int, true_cm: float, n_scans: int) -> None:
        self._takes += 1
        self._commands.put(("station_begin", int(index), float(true_cm), int(n_scans), self._takes))

    def station_end(self, index: int, accepted: bool) -> None:
        # an int assignment is atomic: the streaming thread sees it at its next scan
        self._ended_take = self._takes
        self._commands.put(("station_end", int(index), bool(accepted)))

    def note(self, text: str) -> None:
        self._commands.put(("note", str(text)))

    def end(self) -> None:
        self._commands.put(("end",))

    def close(self) -> None:
        self._commands.put(("close",))
        self._stop.set()

    def wait(self, timeout_s: float = 5.0) -> bool:
        """Wait for the thread to finish after :meth:`close` (tests, shutdown)."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    # -- the worker thread ------------------------------------------------------
    def _run(self) -> None:
        from irmap_gui.device.simulator import VirtualRobot
        from irmap_gui.store.irlog import LineRecorder, LogWriter

        try:
            self._log_path.parent.mkdir(parents=True, exist_ok=True)
            log = LogWriter(self._log_path, {"port": "virtual:calibration_rig",
                                             "world": "calibration_rig", "seed": self.seed})
        except (OSError, ValueError) as exc:
            self.failed.emit(f"cannot create the calibration recording {self._log_path}: {exc}")
            return
        try:
            if self._robot_factory is not None:
                robot = self._robot_factory(self.world, self.seed)
            else:
                robot = VirtualRobot(self.world, seed=self.seed, follow_path=False)
            _RigLoop(robot, log, LineRecorder(log), self).run()
        except _RigFailure as exc:
            self.failed.emit(str(exc))
        except Exception as exc:  # the thread must report, not die silently
            self.failed.emit(f"the virtual calibration rig stopped: {type(exc).__name__}: {exc}")
        finally:
            log.close()


class _RigFailure(Exception):
    pass


class _RigLoop:
    """The rig thread's state: the robot, the log, the decoder, the clock."""

    #: device time per advance while streaming (one scan period or less)
    STEP_S = 0.02
    #: give up on an answer after this much device time
    ACK_TIMEOUT_S = 2.0

    def __init__(self, robot, log, recorder, source: VirtualRigSource):
        self.robot = robot
        self.log = log
        self.recorder = recorder
        self.src = source
        self.decoder = protocol.FrameDecoder()

    def run(self) -> None:
        src = self.src
        # The robot streams from power-on; the rig only scans during stations.
        self.send(protocol.cmd_stop())
        self.expect_ack("STOP")
        if src.scan_period_ms is not None:
            self.send(protocol.cmd_rate(int(src.scan_period_ms)))
            self.expect_ack("RATE")
        while not src._stop.is_set():
            try:
                cmd = src._commands.get(timeout=0.2)
            except queue.Empty:
                continue
            if cmd[0] == "close":
                break
            self.execute(cmd)
        # Closing must not lose what the GUI already said: the events queued
        # before close (a station's end, a note, calibration_end) still go
        # into the log; nothing more is sent to the device.
        while True:
            try:
                cmd = src._commands.get_nowait()
            except queue.Empty:
                return
            if cmd[0] in ("station_end", "note", "end"):
                self.execute(cmd)

    def execute(self, cmd: tuple) -> None:
        src = self.src
        kind = cmd[0]
        if kind == "begin":
            self.log.write_event("calibration_begin", plan=cmd[1])
        elif kind == "plate":
            true_cm = cmd[1]
            self.send(protocol.cmd_plate(int(round(true_cm * 10.0))))
            self.expect_ack("PLATE")
            src.plate_placed.emit(true_cm)
        elif kind == "station_begin":
            _, index, true_cm, n, take = cmd
            self.log.write_event("station_begin", index=index, true_cm=true_cm)
            self.stream(n, take)
        elif kind == "station_end":
            self.log.write_event("station_end", index=cmd[1], accepted=cmd[2])
        elif kind == "note":
            self.log.write_event("note", text=cmd[1])
        elif kind == "end":
            self.log.write_event("calibration_end")

    def send(self, line: bytes) -> None:
        self.log.write_tx(line)
        self.robot.handle(line)

    def advance(self, dt_s: float) -> list:
        if self.src.time_factor:
            # paced: device time runs at time_factor x the wall clock
            if self.src._stop.wait(dt_s / self.src.time_factor):
                return []
        data = self.robot.advance(dt_s)
        if not data:
            return []
        self.recorder.feed(data, time.time())
        return self.decoder.feed(data)

    def expect_ack(self, name: str) -> None:
        waited = 0.0
        while waited <= self.ACK_TIMEOUT_S and not self.src._stop.is_set():
            for frame in self.advance(0.0 if waited == 0.0 else self.STEP_S):
                if isinstance(frame, protocol.AckFrame) and frame.command == name:
                    if not frame.ok:
                        raise _RigFailure(f"the virtual rig refused {name}: {frame.message}")
                    return
            waited += self.STEP_S
        if not self.src._stop.is_set():
            raise _RigFailure(f"the virtual rig did not answer {name} within "
                              f"{self.ACK_TIMEOUT_S:g} s")

    def stream(self, n_scans: int, take: int) -> None:
        """Deliver ``n_scans`` scans (fewer if the GUI ends the take), then stop."""
        src = self.src
        self.send(protocol.cmd_start())
        sent = 0
        # a scan period is at most 0.16 s: n scans need at most 0.16 n s of
        # device time; give up well after that (the device stopped scanning)
        budget_s = (n_scans + 10) * 0.16 * 3 + 1.0
        t = 0.0
        while sent < n_scans and not src._stop.is_set() and src._ended_take < take:
            if t > budget_s:
                raise _RigFailure(f"the virtual rig sent {sent} of {n_scans} scans in "
                                  f"{t:.0f} s of device time")
            for frame in self.advance(self.STEP_S):
                if isinstance(frame, protocol.ScanFrame) and sent < n_scans:
                    # the robot stands still: a calibration scan needs no pose
                    src.scan_received.emit(Scan(seq=frame.seq, t_s=frame.t_ms / 1000.0,
                                                ranges_cm=frame.ranges_cm(),
                                                host_t_s=time.time()), take)
                    sent += 1
            t += self.STEP_S
        self.send(protocol.cmd_stop())
        self.expect_ack("STOP")


# --------------------------------------------------------------------------
# the live link


class LinkSource(CalibrationSource):
    """The main window's live connection as a calibration source.

    The user places the plate; the scanner keeps streaming and the wizard
    takes the scans that follow each ``station_begin``.

    Parameters
    ----------
    scans : Qt signal carrying :class:`~irmap_gui.core.scan.Scan`
        A bound signal that emits every assembled scan of the link (e.g. the
        mapping worker's ``scan_received``); connected queued to this source.
    record_event : callable ``(name: str, fields: dict) -> None``
        Writes a host event into the main recording (thread-safe, never
        blocks: e.g. a queued signal to the worker).
    port : str
        Names the connection in the wizard.
    log_path : str or None
        The recording the events go to, when one is running.

    The owner emits :attr:`failed` with the reason when the link is lost
    while the wizard is open: the wizard stops collecting and says so.
    """

    def __init__(self, scans, record_event, *, port: str = "", log_path: str | None = None,
                 parent=None):
        super().__init__(parent)
        self._scans = scans
        self._record = record_event
        self._log_path = log_path
        self.port = port
        self.description = f"the robot on {port}" if port else "the connected robot"
        self._connected = False
        self._takes = 0

    @property
    def log_path(self) -> str | None:
        return self._log_path

    @Slot(object)
    def _on_scan(self, scan) -> None:
        # a slot of this GUI-thread object: scans from the worker's thread arrive queued
        if isinstance(scan, Scan):
            self.scan_received.emit(scan, self._takes)

    def begin(self, plan: dict) -> None:
        if not self._connected:
            self._scans.connect(self._on_scan)
            self._connected = True
        self._record("calibration_begin", {"plan": dict(plan)})

    def station_begin(self, index: int, true_cm: float, n_scans: int) -> None:
        self._takes += 1
        self._record("station_begin", {"index": int(index), "true_cm": float(true_cm)})

    def station_end(self, index: int, accepted: bool) -> None:
        self._record("station_end", {"index": int(index), "accepted": bool(accepted)})

    def note(self, text: str) -> None:
        self._record("note", {"text": str(text)})

    def end(self) -> None:
        self._record("calibration_end", {})

    def close(self) -> None:
        if self._connected:
            try:
                self._scans.disconnect(self._on_scan)
            except (RuntimeError, TypeError):
                pass  # the worker already went away
            self._connected = False


class RecordedRunSource(CalibrationSource):
    """A calibration run read back from its recording: nothing is collected.

    The wizard fits and trains again on the stations of the log; nothing is
    written (the recording is never changed).
    """

    def __init__(self, log_path, parent=None):
        super().__init__(parent)
        self._log_path = str(log_path)
        self.description = f"the recording {self._log_path}"

    @property
    def log_path(self) -> str:
        return self._log_path

    def begin(self, plan: dict) -> None:
        pass

    def station_begin(self, index: int, true_cm: float, n_scans: int) -> None:
        pass

    def station_end(self, index: int, accepted: bool) -> None:
        pass

    def end(self) -> None:
        pass


def plan_duration_s(n_stations: int, scans_per_station: int, scan_period_s: float = 0.16) -> float:
    """Scanning time of a plan on the real scanner, s (placing the plate not included)."""
    return float(n_stations) * float(scans_per_station) * scan_period_s


def format_duration(seconds: float) -> str:
    """'about 16 min', '45 s'."""
    if not math.isfinite(seconds):
        return "unknown"
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"about {seconds / 60.0:.0f} min"
