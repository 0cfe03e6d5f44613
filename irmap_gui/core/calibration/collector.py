"""A calibration run as it is taken: the plan and the station collector the
wizard drives from its worker (begin/feed/accept/retake/skip return the
events to log)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from irmap_gui.core.calibration.statistics import (
    MIN_VALID_READINGS, CalibrationError, CalibrationTable, check_station,
    station_stats,
)
from irmap_gui.core.scan import Scan
from irmap_gui.errors import UserError


@dataclass(frozen=True)
class CalibrationPlan:
    """What a calibration run collects.

    Attributes
    ----------
    stations_cm : tuple of float
        True plate distances, in the order they are taken.
    scans_per_station : int
        Readings per station (the paper: 200).
    beams : "centre" or tuple of int
        The centre beam alone, or beam indices averaged per scan.
    centre_beam : int or None
        The index of the centre beam, for a scanner whose straight-ahead beam
        is not the middle one (a URG-04LX's); None: ``n_beams // 2``. See
        :func:`plan_for_sensor`.
    """

    stations_cm: tuple = tuple(float(d) for d in range(10, 301, 10))
    scans_per_station: int = 200
    beams: object = "centre"
    centre_beam: int | None = None

    def __post_init__(self):
        st = tuple(float(d) for d in self.stations_cm)
        object.__setattr__(self, "stations_cm", st)
        if self.centre_beam is not None:
            object.__setattr__(self, "centre_beam", int(self.centre_beam))
        if not isinstance(self.beams, str):
            object.__setattr__(self, "beams", tuple(int(b) for b in self.beams))

    def validate(self, n_beams: int = 91) -> None:
        if not self.stations_cm:
            raise UserError("calibration plan has no stations")
        bad = [d for d in self.stations_cm if not (math.isfinite(d) and d > 0)]
        if bad:
            raise UserError(f"calibration plan station {bad[0]!r} cm is not a positive distance")
        if len(set(self.stations_cm)) != len(self.stations_cm):
            raise UserError("calibration plan lists a station twice")
        if int(self.scans_per_station) < 2:
            raise UserError(
                f"calibration plan needs at least 2 scans per station, got {self.scans_per_station}"
            )
        if isinstance(self.beams, str):
            if self.beams != "centre":
                raise UserError(f"calibration plan beams must be 'centre' or a list, got {self.beams!r}")
        else:
            if not self.beams:
                raise UserError("calibration plan beam list is empty")
            out = [b for b in self.beams if not 0 <= b < n_beams]
            if out:
                raise UserError(f"calibration plan beam {out[0]} is outside 0..{n_beams - 1}")
        if self.centre_beam is not None and not 0 <= self.centre_beam < n_beams:
            raise UserError(f"calibration plan centre beam {self.centre_beam} is outside 0..{n_beams - 1}")

    def to_dict(self) -> dict:
        d = {
            "stations_cm": list(self.stations_cm),
            "scans_per_station": int(self.scans_per_station),
            "beams": self.beams if isinstance(self.beams, str) else list(self.beams),
        }
        if self.centre_beam is not None:  # absent for the middle beam: the PB9-01's files stay as they were
            d["centre_beam"] = int(self.centre_beam)
        return d

    @classmethod
    def from_dict(cls, d) -> "CalibrationPlan":
        if not isinstance(d, dict):
            raise UserError("calibration plan must be an object")
        try:
            plan = cls(
                stations_cm=tuple(d.get("stations_cm", ())),
                scans_per_station=int(d.get("scans_per_station", 200)),
                beams=d.get("beams", "centre"),
                centre_beam=d.get("centre_beam"),
            )
        except (TypeError, ValueError) as exc:
            raise UserError(f"calibration plan is malformed: {exc}") from None
        return plan


#: Stations a plan made from a sensor profile aims at (the paper's: 30).
PLAN_STATIONS = 30


def _nice_step(step: float) -> float:
    """The smallest 1, 2 or 5 × 10^k cm at least ``step``."""
    k = 10.0 ** math.floor(math.log10(step))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * k >= step - 1e-9:
            return m * k
    return 10.0 * k


def plan_for_sensor(spec, *, scans_per_station: int = 200, beams="centre") -> CalibrationPlan:
    """The default calibration plan of a scanner, from its profile.

    About :data:`PLAN_STATIONS` stations spread over the profile's measuring
    range (up to its R_max), at a round spacing (1, 2 or 5 × 10^k cm), from the first multiple
    of the spacing at or beyond the range's near end to its far end; the
    centre beam is the profile's straight-ahead beam. For the PB9-01
    (10–300 cm) this is the paper's plan: every 10 cm from 10 to 300 cm.
    For a URG-04LX (2–560 cm): every 20 cm from 20 to 560 cm.
    """
    # a plate beyond the mapping range (an LMS200's 81.9 m) calibrates nothing the map uses
    lo, hi = float(spec.min_range_cm), min(float(spec.max_range_cm), float(spec.r_max_cm))
    step = _nice_step(max((hi - lo) / (PLAN_STATIONS - 1), 1.0))
    first = math.ceil(max(lo, step) / step - 1e-9) * step
    n = int(math.floor((hi - first) / step + 1e-9)) + 1
    stations = tuple(round(first + i * step, 3) for i in range(max(n, 1)))
    centre = int(spec.centre_beam)
    return CalibrationPlan(stations_cm=stations, scans_per_station=int(scans_per_station), beams=beams,
                           centre_beam=None if centre == int(spec.n_beams) // 2 else centre)


def scan_reading_cm(ranges_cm, beams="centre", centre_beam: int | None = None) -> float:
    """The calibration reading of one scan, cm (NaN = no return).

    Parameters
    ----------
    ranges_cm : (n_beams,) array_like
        Raw ranges of the scan, NaN = no return.
    beams : "centre" or sequence of int
        The centre beam, or beams whose valid readings are averaged.
    centre_beam : int or None
        The centre beam's index (None: ``n_beams // 2``).
    """
    r = np.asarray(ranges_cm, dtype=float)
    if isinstance(beams, str):
        return float(r[r.size // 2 if centre_beam is None else centre_beam])
    v = r[list(beams)]
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


@dataclass
class _Station:
    index: int
    true_cm: float
    readings_cm: list = field(default_factory=list)


class StationCollector:
    """Collects a calibration run one station at a time (pure, no I/O, no Qt).

    The wizard's worker calls :meth:`begin` when the plate is in place, feeds
    every scan with :meth:`feed`, shows :meth:`stats`, :meth:`progress` and
    :meth:`warning`, and ends the station with :meth:`accept`,
    :meth:`retake` or :meth:`skip`. Each of these returns the host event to
    record in the log (``{"event": name, ...fields}``, see
    ``docs/architecture.md``), so that a recorded run can be refitted with
    :func:`calibration_from_log`.

    Parameters
    ----------
    plan : CalibrationPlan
    n_beams : int
        Beams per scan (checked against the plan's beam list).
    min_valid : int
        Valid readings a station needs to be accepted.
    """

    def __init__(self, plan: CalibrationPlan | None = None, *, n_beams: int = 91,
                 min_valid: int = MIN_VALID_READINGS):
        self.plan = plan or CalibrationPlan()
        self.plan.validate(n_beams)
        self.min_valid = int(min_valid)
        self._index = 0
        self._current: _Station | None = None
        self.accepted: dict[int, np.ndarray] = {}

    # -- state ------------------------------------------------------------
    @property
    def index(self) -> int:
        """Index of the current station in the plan (== number of stations when done)."""
        return self._index

    @property
    def done(self) -> bool:
        return self._index >= len(self.plan.stations_cm)

    @property
    def collecting(self) -> bool:
        return self._current is not None

    @property
    def true_cm(self) -> float:
        """The current station's plate distance, cm."""
        if self.done:
            raise UserError("the calibration run is over: every station is done")
        return self.plan.stations_cm[self._index]

    @property
    def is_full(self) -> bool:
        return self._current is not None and len(self._current.readings_cm) >= self.plan.scans_per_station

    def readings_cm(self) -> np.ndarray:
        """(K,) readings of the current station so far (NaN = no return)."""
        return np.array(self._current.readings_cm if self._current else [], dtype=float)

    def progress(self) -> tuple[int, int]:
        """(scans collected at this station, scans wanted)."""
        return (len(self._current.readings_cm) if self._current else 0, self.plan.scans_per_station)

    def stats(self) -> tuple[float, float, int]:
        """Running (mean, std, n_valid) of the current station (see :func:`station_stats`)."""
        return station_stats(self.readings_cm())

    def warning(self) -> str | None:
        """A plausibility warning for the current station, or None.

        Meaningful after a few scans; until 10 scans are in it stays quiet.
        """
        r = self.readings_cm()
        if r.size < 10:
            return None
        problems = check_station(self.true_cm, r, min_valid=min(self.min_valid, r.size))
        return problems[0] if problems else None

    # -- actions ----------------------------------------------------------
    def begin_event(self) -> dict:
        """The ``calibration_begin`` event of this run."""
        return {"event": "calibration_begin", "plan": self.plan.to_dict()}

    def end_event(self) -> dict:
        return {"event": "calibration_end"}

    def begin(self) -> dict:
        """Start collecting the current station; returns its ``station_begin`` event."""
        if self._current is not None:
            raise UserError(f"station {self.true_cm:g} cm is already being collected")
        true_cm = self.true_cm
        self._current = _Station(self._index, true_cm)
        return {"event": "station_begin", "index": self._index, "true_cm": true_cm}

    def feed(self, scan: Scan) -> bool:
        """Add one scan's reading to the current station.

        Scans that arrive while no station is being collected, or after it
        is full, are ignored. Returns True when this scan filled the station.
        """
        if self._current is None or self.is_full:
            return False
        r = np.asarray(scan.ranges_cm, dtype=float)
        if not isinstance(self.plan.beams, str) and max(self.plan.beams) >= r.size:
            raise UserError(f"scan has {r.size} beams; the plan averages beam {max(self.plan.beams)}")
        self._current.readings_cm.append(scan_reading_cm(r, self.plan.beams, self.plan.centre_beam))
        return self.is_full

    def accept(self, *, force: bool = False) -> dict:
        """Keep the current station and move on; returns its ``station_end`` event.

        Raises :class:`CalibrationError` (the station stays open: retake or
        skip it) when :func:`check_station` finds a problem, unless
        ``force`` (which still needs ``min_valid`` valid readings).
        """
        st = self._require_current()
        r = np.array(st.readings_cm, dtype=float)
        problems = check_station(st.true_cm, r, min_valid=self.min_valid)
        n_valid = station_stats(r)[2]
        if problems and not force:
            raise CalibrationError(problems[0])
        if n_valid < self.min_valid:
            few = [p for p in problems if "too few valid" in p]
            raise CalibrationError(few[0] if few else problems[0])
        self.accepted[st.index] = r
        self._current = None
        self._index += 1
        return {"event": "station_end", "index": st.index, "accepted": True}

    def retake(self) -> dict:
        """Discard the current station's readings; :meth:`begin` it again."""
        st = self._require_current()
        self._current = None
        return {"event": "station_end", "index": st.index, "accepted": False}

    def skip(self) -> dict:
        """Leave the current station out and move to the next.

        Returns the ``station_end`` event, or None if the station had not begun.
        """
        if self.done:
            raise UserError("the calibration run is over: nothing to skip")
        ev = None
        if self._current is not None:
            ev = {"event": "station_end", "index": self._current.index, "accepted": False}
        self._current = None
        self._index += 1
        return ev

    def _require_current(self) -> _Station:
        if self._current is None:
            raise UserError("no station is being collected (begin one first)")
        return self._current

    # -- results ----------------------------------------------------------
    def table(self) -> CalibrationTable:
        """The accepted stations as a table (sorted by distance)."""
        idx = sorted(self.accepted)
        return CalibrationTable.from_readings(
            [self.plan.stations_cm[i] for i in idx], [self.accepted[i] for i in idx]
        )

    def station_readings(self) -> list[np.ndarray]:
        """Readings of the accepted stations, in the order of :meth:`table`'s rows."""
        idx = sorted(self.accepted, key=lambda i: self.plan.stations_cm[i])
        return [self.accepted[i] for i in idx]
