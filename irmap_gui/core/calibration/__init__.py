"""Calibration of the scanner: station statistics, eq. 1, the corrector, the file.

The paper's procedure (§II.B): a plate stands in front of the robot at 10,
20, …, 300 cm; 200 readings are taken at each station and averaged. The
means against the true distances train the nonlinearity corrector (eq. 2,
:mod:`irmap_gui.core.training`); the standard deviations against the mean
measured distances give the second-order polynomial of the random error
(eq. 1, :func:`fit_sigma`).

Qt-free, in five parts, all names importable from here:

- :mod:`.statistics`: station statistics, :class:`CalibrationTable`, eq. 1, the checks;
- :mod:`.collector`: :class:`CalibrationPlan` and the :class:`StationCollector`
  the wizard drives from its worker;
- :mod:`.file`: :class:`Calibration` and its versioned JSON file;
- :mod:`.fitting`: :func:`fit_calibration` (checks, eq. 1, training) and :func:`error_stats`;
- :mod:`.logged_run`: the stations of a recorded run (:func:`stations_from_replay`).

Units: cm, except the corrector (metres).
"""

from irmap_gui.core.calibration.collector import (
    PLAN_STATIONS, CalibrationPlan, StationCollector, plan_for_sensor, scan_reading_cm,
)
from irmap_gui.core.calibration.file import FORMAT_NAME, FORMAT_VERSION, Calibration
from irmap_gui.core.calibration.fitting import error_stats, fit_calibration
from irmap_gui.core.calibration.logged_run import LoggedRun, stations_from_replay, stations_from_stream
from irmap_gui.core.calibration.statistics import (
    MIN_RETURN_FRACTION, MIN_STATIONS, MIN_VALID_READINGS, CalibrationError, CalibrationTable,
    check_station, check_table, fit_sigma, station_stats,
)

__all__ = [
    "FORMAT_NAME", "FORMAT_VERSION", "MIN_RETURN_FRACTION", "PLAN_STATIONS", "plan_for_sensor", "MIN_STATIONS", "MIN_VALID_READINGS",
    "Calibration", "CalibrationError", "CalibrationPlan", "CalibrationTable", "LoggedRun",
    "StationCollector", "check_station", "check_table", "error_stats", "fit_calibration",
    "fit_sigma", "scan_reading_cm", "station_stats", "stations_from_replay", "stations_from_stream",
]
