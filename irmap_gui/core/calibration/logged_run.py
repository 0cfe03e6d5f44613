"""A recorded calibration run: its stations rebuilt from the events and scans
of a log, in log order (``irmap calibrate``, the wizard's re-fit)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from irmap_gui.core.calibration.collector import CalibrationPlan, scan_reading_cm
from irmap_gui.core.calibration.statistics import (
    MIN_VALID_READINGS, CalibrationError, CalibrationTable, check_station,
)
from irmap_gui.core.scan import Scan
from irmap_gui.errors import UserError


@dataclass(frozen=True, eq=False)
class LoggedRun:
    """The stations of a recorded calibration run.

    Attributes
    ----------
    table : CalibrationTable
        The usable accepted stations.
    readings_cm : list of (K_i,) ndarray
        Their readings, in the table's row order.
    plan : CalibrationPlan
    problems : list of str
        Stations left out and why, truncated runs and the like.
    """

    table: CalibrationTable
    readings_cm: list
    plan: CalibrationPlan
    problems: list


def stations_from_stream(items, *, source: str = "log", min_valid: int = MIN_VALID_READINGS,
                         beams=None) -> LoggedRun:
    """Rebuild the stations of a calibration run from events and scans in log order.

    Parameters
    ----------
    items : iterable
        Host events as dicts (``{"event": name, ...}``, see
        ``docs/architecture.md``) and :class:`~irmap_gui.core.scan.Scan`
        objects, in the order they were recorded.
    source : str
        Named in messages (the log's path).
    min_valid : int
        Valid readings a station needs; stations with fewer, or that fail
        another :func:`check_station` test, are left out (see ``problems``).
    beams : "centre" or sequence of int, optional
        The beams read per scan; by default those of the run's plan (every
        scan holds all beams, so a run can be refitted with others).

    Raises
    ------
    CalibrationError
        No calibration run in the stream, or no usable station.
    """
    plan = None
    current = None  # (index, true_cm, readings list)
    kept: dict[int, tuple[float, np.ndarray]] = {}
    problems: list[str] = []
    runs = 0
    for item in items:
        if isinstance(item, Scan):
            if current is not None and plan is not None:
                n = np.asarray(item.ranges_cm).size
                if not isinstance(plan.beams, str) and max(plan.beams) >= n:
                    raise CalibrationError(
                        f"{source}: the calibration reads beam {max(plan.beams)}, "
                        f"but the scans have {n} beams (beams 0..{n - 1})"
                    )
                current[2].append(scan_reading_cm(item.ranges_cm, plan.beams, plan.centre_beam))
            continue
        if not isinstance(item, dict):
            continue
        name = item.get("event")
        if name == "calibration_begin":
            runs += 1
            if runs > 1:
                problems.append(f"{source}: a second calibration run starts; the last one is used")
                kept.clear()
            try:
                plan = CalibrationPlan.from_dict(item.get("plan", {}))
                if beams is not None:
                    plan = CalibrationPlan(plan.stations_cm, plan.scans_per_station, beams, plan.centre_beam)
                plan.validate(n_beams=10**6)  # the beam count is checked against the scans
            except UserError as exc:
                raise CalibrationError(f"{source}: calibration_begin: {exc}") from None
            current = None
        elif plan is None:
            continue
        elif name == "station_begin":
            if current is not None:
                problems.append(
                    f"{source}: station {current[1]:g} cm began but never ended; left out"
                )
            try:
                idx = int(item["index"])
                true_cm = float(item["true_cm"])
            except (KeyError, TypeError, ValueError, OverflowError):
                true_cm = float("nan")
            if not (math.isfinite(true_cm) and true_cm > 0):
                got = {k: item.get(k) for k in ("index", "true_cm")}
                problems.append(
                    f"{source}: a station_begin event has no valid index/true_cm ({got}); left out"
                )
                current = None
                continue
            current = (idx, true_cm, [])
        elif name == "station_end":
            if current is None:
                continue
            if item.get("index", current[0]) != current[0]:
                problems.append(
                    f"{source}: station_end of station {item.get('index')!r} closes station "
                    f"{current[0]} ({current[1]:g} cm); left out"
                )
            elif item.get("accepted") is True:
                kept[current[0]] = (current[1], np.array(current[2], dtype=float))
            current = None
        elif name == "calibration_end":
            if current is not None:
                problems.append(
                    f"{source}: station {current[1]:g} cm was still open at the end; left out"
                )
            current = None
    if plan is None:
        raise CalibrationError(
            f"{source}: no calibration run in this log (no calibration_begin event); "
            "record one with the calibration wizard or the calibration-rig world"
        )
    if current is not None:
        problems.append(f"{source}: the log ends inside station {current[1]:g} cm; left out")
    true_list, readings = [], []
    seen_true = set()
    for idx in sorted(kept):
        true_cm, r = kept[idx]
        bad = check_station(true_cm, r, min_valid=min_valid)
        if bad:
            problems.extend(f"{source}: {p.split('; retake')[0]}; left out" for p in bad)
            continue
        if true_cm in seen_true:
            problems.append(f"{source}: station {true_cm:g} cm was accepted twice; the later is used")
            j = true_list.index(true_cm)
            del true_list[j], readings[j]
        seen_true.add(true_cm)
        true_list.append(true_cm)
        readings.append(r)
    if not true_list:
        raise CalibrationError(
            f"{source}: no usable station in the calibration run"
            + (f" ({problems[0]})" if problems else "")
        )
    order = np.argsort(true_list, kind="stable")
    readings = [readings[i] for i in order]
    table = CalibrationTable.from_readings([true_list[i] for i in order], readings)
    return LoggedRun(table=table, readings_cm=readings, plan=plan, problems=problems)


def stations_from_replay(replay, *, source: str | None = None,
                         min_valid: int = MIN_VALID_READINGS, beams=None,
                         progress=None) -> LoggedRun:
    """Rebuild a calibration run from a decoded log.

    Parameters
    ----------
    replay : irmap_gui.store.replay.Replay
        Or anything with ``events`` (each with ``name``, ``fields`` and
        ``scans_before``: how many scans arrived before it), ``iter_scans()``
        and, optionally, ``problems`` and ``bad_frames``. Passed in rather
        than opened here so that the core does not depend on the store.
    source : str, optional
        Named in messages; the replay's ``path`` by default.
    min_valid, beams
        As for :func:`stations_from_stream`.
    progress : callable(done, total), optional
        Called every 256 scans with the scans read and the replay's
        ``n_scans`` (when it has one).

    Returns
    -------
    LoggedRun
        With the log's unreadable lines and rejected frames added to
        ``problems``.
    """
    source = source or str(getattr(replay, "path", "log"))
    events = [(int(e.scans_before), {"event": e.name, **e.fields}) for e in replay.events]

    total = int(getattr(replay, "n_scans", 0) or 0)

    def stream():
        k = 0
        for i, scan in enumerate(replay.iter_scans()):
            while k < len(events) and events[k][0] <= i:
                yield events[k][1]
                k += 1
            if progress is not None and i % 256 == 0:
                progress(i, total)
            yield scan
        for _, ev in events[k:]:
            yield ev
        if progress is not None:
            progress(total, total)

    run = stations_from_stream(stream(), source=source, min_valid=min_valid, beams=beams)
    notes = [str(p) for p in getattr(replay, "problems", [])[:5]]
    bad = int(getattr(replay, "bad_frames", 0) or 0)
    if bad:
        notes.append(f"{source}: {bad} damaged frame(s) were rejected (their scans are missing)")
    run.problems.extend(notes)
    return run
