"""A recorded calibration run read back from its log.

The log is decoded through the live path (:class:`~irmap_gui.store.replay.Replay`)
and its stations rebuilt from the ``calibration_begin`` / ``station_begin`` /
``station_end`` events (:func:`~irmap_gui.core.calibration.stations_from_replay`).
``irmap calibrate``, the paper's report and the wizard's "recorded run" read
runs this way.
"""

from __future__ import annotations

from pathlib import Path

from irmap_gui.core.calibration import MIN_VALID_READINGS, LoggedRun
from irmap_gui.errors import UserError


def read_calibration_run(path, *, beams=None, min_valid: int = MIN_VALID_READINGS,
                         progress=None, spec=None) -> LoggedRun:
    """The stations of the calibration run recorded in a log.

    Parameters
    ----------
    path : path-like
        An ``.irlog``.
    beams : "centre" or sequence of int, optional
        Override the beams of the run's plan.
    min_valid : int
        Valid readings a station needs.
    progress : callable ``(stage: str, done: int, total: int)``, optional
        Called while the log is indexed (``stage`` "indexing", bytes) and
        while its stations are collected ("collecting", scans).
    spec : SensorSpec, optional
        The scanner of the run (``--sensor``); by default the one the log's
        header names, and a PB9-01 for a header that names none (the format's
        default: every log before sensor profiles).

    Returns
    -------
    LoggedRun
        ``table``, ``readings_cm``, ``plan``, ``problems``.

    Raises
    ------
    UserError
        No such file, or no calibration run in it (the message names the file).
    """
    from irmap_gui.core.calibration import stations_from_replay
    from irmap_gui.core.spec import PB9_01
    from irmap_gui.store.readers import irlog_spec
    from irmap_gui.store.replay import Replay

    p = Path(path)
    if not p.is_file():
        raise UserError(f"{path}: no such log file")
    say = progress or (lambda stage, done, total: None)
    if spec is None:
        spec = irlog_spec(p, PB9_01)  # a damaged header raises FormatError naming the file
    replay = Replay(p, spec, progress=lambda done, total: say("indexing", done, total))
    return stations_from_replay(replay, source=str(path), beams=beams, min_valid=min_valid,
                                progress=lambda done, total: say("collecting", done, total))


def calibration_from_log(path, *, beams=None):
    """``(table, readings per station)`` of the calibration run in a log.

    Returns
    -------
    table : CalibrationTable
    readings_cm : list of (K_i,) ndarray
        Raw readings of each table row (NaN = no return).
    """
    run = read_calibration_run(path, beams=beams)
    return run.table, run.readings_cm
