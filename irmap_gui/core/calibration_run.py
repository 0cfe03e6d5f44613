"""The rules of one calibration run, without Qt: the stations' state machine,
the hold-out split and the check record.

The calibration wizard drives a :class:`StationFlow` and draws what it says;
``irmap calibrate`` and the paper's report build the same check record with
:func:`check_record`. So the rules live once, here, and are tested without a
window (``tests/core/test_calibration_run.py``).

A run's stations go through these steps (:class:`Step`)::

    idle ─start─> moving ─plate placed─> ready ─begin─> collecting ─full─┬─> (accepted) next station
                  (a rig moves it)      (or ready at once by hand)       └─> problem ─retake─> ready
                                                                                    ─keep anyway─> (accepted)
    any station step ─skip─> next station;   no station left ─> done;   the source failed ─> failed

The source is anything with ``moves_plate``, ``place_plate(true_cm)``,
``station_begin(index, true_cm, n_scans)`` and ``station_end(index, accepted)``
(the wizard's :class:`~irmap_gui.ui.calibration_sources.CalibrationSource`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from irmap_gui.core.calibration import (
    MIN_STATIONS, CalibrationError, CalibrationPlan, CalibrationTable, StationCollector,
    error_stats, station_stats,
)
from irmap_gui.core.spec import SIGMA_PAPER, sigma_cm

#: How the wizard's "check on stations not trained on" picks them (see :func:`split_holdout`).
HOLDOUT_RULE = "every third station of this run"


class Step(str, enum.Enum):
    """Where a run stands (a ``str``, so ``Step.DONE == "done"``)."""

    IDLE = "idle"
    MOVING = "moving"
    READY = "ready"
    COLLECTING = "collecting"
    PROBLEM = "problem"
    DONE = "done"
    FAILED = "failed"


#: Steps with a station in hand that Skip can leave.
SKIPPABLE = (Step.READY, Step.MOVING, Step.COLLECTING, Step.PROBLEM)


class CalibrationRun:
    """The stations of one run: accepted readings, skipped and left-out stations.

    ``accepted`` maps a plan index to the station's readings (cm, NaN = no
    return); ``skipped`` holds skipped plan indices; ``left_out`` the true
    distances the user left out of the fit. ``source`` is whatever delivers
    the scans (opaque here).
    """

    def __init__(self, plan: CalibrationPlan, source=None):
        self.plan = plan
        self.source = source
        self.accepted: dict[int, np.ndarray] = {}
        self.skipped: set[int] = set()
        self.left_out: set[float] = set()
        self.ended = False
        self.failed = False
        self.seed: int | None = None
        self.problems: list[str] = []

    def stations(self):
        """(true_cm, readings) of accepted stations, sorted by distance."""
        idx = sorted(self.accepted, key=lambda i: self.plan.stations_cm[i])
        return [(self.plan.stations_cm[i], self.accepted[i]) for i in idx]

    def table(self, *, with_left_out: bool = False):
        """(CalibrationTable or None, readings list) of the accepted stations."""
        st = [(d, r) for d, r in self.stations() if with_left_out or d not in self.left_out]
        st = [(d, r) for d, r in st if station_stats(r)[2] >= 2]
        if not st:
            return None, []
        table = CalibrationTable.from_readings([d for d, _ in st], [r for _, r in st])
        return table, [r for _, r in st]


@dataclass(frozen=True)
class Counts:
    """The readings of the station in hand, all from one moment.

    ``taken`` scans of ``wanted``, ``valid`` of them with a return; the bar,
    the text and the histogram are drawn from the same ``Counts`` so that
    they never disagree.
    """

    taken: int
    wanted: int
    valid: int
    readings_cm: np.ndarray
    mean_cm: float
    std_cm: float


class StationFlow:
    """The state machine of a run's stations (see the module docstring).

    Parameters
    ----------
    run : CalibrationRun
        Its ``accepted`` and ``skipped`` are filled as stations end.
    source
        Told when a station begins and ends and where to put the plate.
    n_beams : int
        Beams per scan, checked against the plan's beams.
    """

    def __init__(self, run: CalibrationRun, source, *, n_beams: int):
        self.run = run
        self.source = source
        self.n_beams = int(n_beams)
        self.step = Step.IDLE
        self.todo: list[int] = []
        self.current: int | None = None
        self.collector: StationCollector | None = None
        #: counts the takes, so that scans of an abandoned take are told apart
        self.take = 0
        #: a station with a problem that may still be kept ("Keep it anyway")
        self.keepable = False

    # -- where we are ------------------------------------------------------------
    @property
    def total(self) -> int:
        return len(self.run.plan.stations_cm)

    @property
    def true_cm(self) -> float | None:
        return None if self.current is None else float(self.run.plan.stations_cm[self.current])

    @property
    def number(self) -> int:
        """The station in hand, counted from 1 (0 when none)."""
        return 0 if self.current is None else self.current + 1

    def counts(self) -> Counts:
        """The readings of the station in hand (empty when none)."""
        c = self.collector
        r = c.readings_cm() if c is not None else np.zeros(0)
        mean, std, n = station_stats(r)
        wanted = int(self.run.plan.scans_per_station)
        return Counts(taken=int(r.size), wanted=wanted, valid=int(n), readings_cm=r,
                      mean_cm=float(mean), std_cm=float(std))

    # -- moves ------------------------------------------------------------------
    def start(self) -> Step:
        """Every station of the plan to do, the first one in hand."""
        self.todo = list(range(self.total))
        return self.next_station()

    def next_station(self) -> Step:
        """Take the next station of the list, or end with DONE."""
        self.collector = None
        self.keepable = False
        if not self.todo:
            self.current = None
            self.step = Step.DONE
            return self.step
        self.current = self.todo[0]
        self.collector = self._new_collector()
        if self.source.moves_plate:
            self.step = Step.MOVING
            self.source.place_plate(self.true_cm)
        else:
            self.step = Step.READY
        return self.step

    def plate_placed(self, true_cm: float) -> bool:
        """The source put the plate at ``true_cm``: ready, if it is this station's."""
        if self.step != Step.MOVING or self.current is None or self.run.ended:
            return False
        if abs(true_cm - self.true_cm) > 1e-6:
            return False  # an answer to an earlier station's move
        self.step = Step.READY
        return True

    def begin(self) -> bool:
        """Start taking the readings (READY only)."""
        if self.step != Step.READY or self.collector is None:
            return False
        self.collector.begin()
        self.take += 1
        self.source.station_begin(self.current, self.true_cm, self.run.plan.scans_per_station)
        self.step = Step.COLLECTING
        return True

    def wants(self, take: int) -> bool:
        """Whether a scan of this take is still wanted."""
        return self.step == Step.COLLECTING and take == self.take and self.collector is not None

    def feed(self, scan) -> bool:
        """One scan of the take in hand; True when the station is full.

        Raises
        ------
        UserError
            The scan cannot be read with the plan (e.g. fewer beams than it
            averages): the take is ended, not accepted.
        """
        try:
            return self.collector.feed(scan)
        except Exception:
            self.collector.retake()
            self.source.station_end(self.current, False)
            raise

    def finish(self) -> CalibrationError | None:
        """The station is full: accept it (then the next is in hand), or PROBLEM.

        Returns the problem, or None when the station was accepted.
        """
        try:
            self.collector.accept()
        except CalibrationError as exc:
            self.step = Step.PROBLEM
            n_valid = station_stats(self.collector.readings_cm())[2]
            self.keepable = n_valid >= self.collector.min_valid
            return exc
        self._accepted()
        return None

    def keep_anyway(self) -> None:
        """Accept a station with a problem (PROBLEM only).

        Raises
        ------
        CalibrationError
            When it cannot be kept (too few valid readings).
        """
        if self.step != Step.PROBLEM:
            return
        self.collector.accept(force=True)
        self._accepted()

    def retake(self) -> bool:
        """The same station again, the plate where it is (COLLECTING or PROBLEM)."""
        if self.step not in (Step.COLLECTING, Step.PROBLEM) or self.collector is None:
            return False
        self.collector.retake()
        self.source.station_end(self.current, False)
        self.collector = self._new_collector()
        self.keepable = False
        self.step = Step.READY
        return True

    def skip(self) -> bool:
        """Go on without the station in hand."""
        if self.step not in SKIPPABLE:
            return False
        if self.collector is not None and self.collector.collecting:
            self.collector.skip()
            self.source.station_end(self.current, False)
        self.run.accepted.pop(self.current, None)
        self.run.skipped.add(self.current)
        self.todo.pop(0)
        self.next_station()
        return True

    def again(self, index: int) -> bool:
        """Collect station ``index`` again: now when all are done, else after this one."""
        if self.step not in (Step.READY, Step.DONE, Step.MOVING) or index == self.current:
            return False
        if self.step == Step.DONE:
            self.todo = [index]
            self.step = Step.IDLE
            self.next_station()
        else:
            if index in self.todo:
                self.todo.remove(index)
            self.todo.insert(1, index)
        return True

    def abandon(self) -> None:
        """End an open take as not accepted (the run is ending); no new take."""
        if self.collector is not None and self.collector.collecting:
            self.collector.retake()
            self.source.station_end(self.current, False)
            self.step = Step.IDLE

    def fail(self) -> None:
        """The source failed: the run cannot go on."""
        self.step = Step.FAILED
        self.run.failed = True

    # -- inside -----------------------------------------------------------------
    def _new_collector(self) -> StationCollector:
        plan = self.run.plan
        return StationCollector(CalibrationPlan(stations_cm=(self.true_cm,),
                                                scans_per_station=plan.scans_per_station,
                                                beams=plan.beams, centre_beam=plan.centre_beam),
                               n_beams=self.n_beams)

    def _accepted(self) -> None:
        self.run.accepted[self.current] = self.collector.accepted[0]
        self.run.skipped.discard(self.current)
        self.source.station_end(self.current, True)


# --------------------------------------------------------------------------
# checking a corrector on stations it was not trained on


def split_holdout(table: CalibrationTable, readings: list):
    """(training table, its readings, held-out table): every third station held out.

    The first and the last station always train, so the network is never
    asked to extrapolate at a held-out station. None when fewer than
    ``MIN_STATIONS`` would be left to train on, or none would be held out.
    """
    n = len(table)
    idx = np.arange(n)
    held = (idx % 3 == 2) & (idx < n - 1)
    if held.sum() == 0 or (~held).sum() < MIN_STATIONS:
        return None

    def sub(mask):
        return CalibrationTable(distances_cm=table.distances_cm[mask],
                                means_cm=table.means_cm[mask], stds_cm=table.stds_cm[mask],
                                counts=table.counts[mask])

    return sub(~held), [r for r, h in zip(readings, held) if not h], sub(held)


def held_out_errors(calibration, table: CalibrationTable) -> dict:
    """A calibration scored on stations it was not trained on.

    :func:`~irmap_gui.core.calibration.error_stats` of its corrector, and
    ``sigma_rms_cm``: the RMS of the stations' standard deviations against
    its eq. 1.
    """
    errors = error_stats(calibration.corrector, table)
    resid = table.stds_cm - calibration.sigma_cm(table.means_cm)
    errors["sigma_rms_cm"] = float(np.sqrt(np.mean(resid**2)))
    return errors


def check_record(log, errors: dict, table: CalibrationTable, *, held_out: str | None = None) -> dict:
    """The ``meta["check"]`` record of a calibration file.

    The figures and the viewer draw the checked stations from it. ``log``
    is where those stations were recorded, ``errors`` their scores
    (:func:`held_out_errors` or ``error_stats``), ``held_out`` how they were
    picked when they come from the training run itself (:data:`HOLDOUT_RULE`).
    """
    record = {"log": None if log is None else str(log)}
    if held_out is not None:
        record["held_out"] = held_out
    record.update(errors)
    record["table"] = table.to_dict()
    return record


def sigma_agreement(coeffs, reference=SIGMA_PAPER, lo_cm: float = 10.0, hi_cm: float = 300.0) -> float:
    """Largest |σ_fitted(d) − σ_reference(d)| over ``lo_cm``..``hi_cm``, cm."""
    d = np.linspace(lo_cm, hi_cm, 291)
    return float(np.max(np.abs(sigma_cm(d, coeffs) - sigma_cm(d, reference))))


__all__ = ["Step", "CalibrationRun", "Counts", "StationFlow", "HOLDOUT_RULE", "split_holdout",
           "held_out_errors", "check_record", "sigma_agreement"]
