"""Where the calibration wizard's scans come from.

A :class:`CalibrationSource` delivers :class:`~irmap_gui.core.scan.Scan`
objects to the wizard through a queued Qt signal and records the run's host
events (``calibration_begin``, ``station_begin``, ``station_end``,
``calibration_end``; see ``docs/architecture.md``) in the same log as the
scans, so that the recording alone is enough to redo the calibration
offline (``irmap calibrate``).

* :class:`VirtualRigSource`: the ``calibration_rig`` world on an in-process
  :class:`~irmap_gui.device.simulator.VirtualRobot` carrying the scanner of
  the wizard's sensor profile (any profile), run by the Qt-free
  :class:`~irmap_gui.device.rig.VirtualRig` on a thread as fast as the
  computer allows (or paced). It moves the plate itself (``$CMD,PLATE,<mm>``),
  its scans come through the same decoder and scan assembler as live data,
  and it writes its own ``.irlog``.
* :class:`LinkSource`: the main window's live connection. The user places
  the plate; scans come from the main window's worker and events go to its
  recording.

The GUI thread never waits on either: commands to the rig go through a queue
its thread drains, and everything comes back as signals.
"""

from __future__ import annotations

import functools
import math

from PySide6.QtCore import QObject, Signal, Slot

from irmap_gui.core.scan import Scan
from irmap_gui.device.rig import VirtualRig
from irmap_gui.store.recorder import Recorder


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
    """The virtual calibration rig (:class:`irmap_gui.device.rig.VirtualRig`) as a source.

    The rig's thread streams each station's scans through the decoder and
    the scan assembler, and records every byte in both directions and every
    host event with the store's :class:`~irmap_gui.store.recorder.Recorder`
    into a new ``.irlog`` at ``log_path``; this class only turns its
    callbacks into the source's signals (queued to the GUI thread).

    Parameters
    ----------
    log_path : path-like
        The recording to create (refused if it exists).
    spec : SensorSpec
        The scanner calibrated (required): the rig simulates it and its
        recording's header names it (a PB9-01's header stays as it always was,
        naming none: the format's default).
    seed, world, time_factor, scan_period_ms, robot_factory
        As :class:`~irmap_gui.device.rig.VirtualRig`'s.
    """

    moves_plate = True

    # The rig's thread reaches the GUI thread through these (queued) and this
    # object's slots emit the public signals there: what was on its way when
    # the source was closed is dropped, where a consumer that had already
    # disconnected would still get it, with no sender to tell it apart.
    _rig_scan = Signal(object, int)
    _rig_plate = Signal(float)
    _rig_failed = Signal(str)

    def __init__(self, log_path, *, spec, seed: int = 0, world="calibration_rig",
                 time_factor: float | None = None, scan_period_ms: int | None = -1,
                 robot_factory=None, parent=None):
        super().__init__(parent)
        self._closed = False
        self._rig_scan.connect(self._on_rig_scan)
        self._rig_plate.connect(self._on_rig_plate)
        self._rig_failed.connect(self._on_rig_failed)
        self.rig = VirtualRig(log_path, functools.partial(_rig_recorder, seed=int(seed), spec=spec),
                              on_scan=self._rig_scan.emit, on_plate=self._rig_plate.emit,
                              on_failed=self._rig_failed.emit, seed=seed, world=world, time_factor=time_factor,
                              scan_period_ms=scan_period_ms, robot_factory=robot_factory,
                              spec=spec)
        self.seed = self.rig.seed
        self.description = (f"virtual calibration rig, a simulated {spec.model} (seed {self.seed}); "
                            f"recording to {self.rig.log_path}")

    @property
    def log_path(self) -> str:
        return str(self.rig.log_path)

    # -- commands from the GUI thread (never block) --------------------------
    def begin(self, plan: dict) -> None:
        self.rig.begin(plan)

    def place_plate(self, true_cm: float) -> None:
        self.rig.place_plate(true_cm)

    def station_begin(self, index: int, true_cm: float, n_scans: int) -> None:
        self.rig.station_begin(index, true_cm, n_scans)

    def station_end(self, index: int, accepted: bool) -> None:
        self.rig.station_end(index, accepted)

    def note(self, text: str) -> None:
        self.rig.note(text)

    def end(self) -> None:
        self.rig.end()

    def close(self) -> None:
        self._closed = True
        self.rig.close()

    @Slot(object, int)
    def _on_rig_scan(self, scan, take: int) -> None:
        if not self._closed:
            self.scan_received.emit(scan, take)

    @Slot(float)
    def _on_rig_plate(self, true_cm: float) -> None:
        if not self._closed:
            self.plate_placed.emit(true_cm)

    @Slot(str)
    def _on_rig_failed(self, text: str) -> None:
        if not self._closed:
            self.failed.emit(text)

    def wait(self, timeout_s: float = 5.0) -> bool:
        """Wait for the rig's thread to finish after :meth:`close` (tests, shutdown)."""
        return self.rig.wait(timeout_s)


def _rig_recorder(path, seed: int, spec) -> Recorder:
    from irmap_gui.store.readers.base import spec_to_dict

    meta = {"port": "virtual:calibration_rig", "world": "calibration_rig", "seed": seed}
    if spec.name != "pb9-01":
        # replay and `irmap calibrate` read the scanner from the header (none: a PB9-01)
        meta["sensor"] = spec_to_dict(spec)
    # no crash-recovery marker: a rig's recording is the wizard's, not a session to recover
    return Recorder(path, meta=meta, marker=False)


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
