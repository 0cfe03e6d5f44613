"""The calibration plan from a sensor profile: the paper's for the PB9-01, the
URG-04LX's own range and centre beam for it."""

from __future__ import annotations

import numpy as np
import pytest

from irmap_gui.core.calibration import (
    CalibrationPlan, StationCollector, plan_for_sensor, scan_reading_cm, stations_from_stream,
)
from irmap_gui.core.scan import Scan
from irmap_gui.core.sensors import load_sensor
from irmap_gui.errors import UserError


def test_the_pb9_01_plan_is_the_papers_and_its_files_are_unchanged():
    plan = plan_for_sensor(load_sensor("pb9-01"))
    assert plan == CalibrationPlan()
    assert plan.stations_cm == tuple(float(d) for d in range(10, 301, 10))
    assert plan.centre_beam is None
    assert plan.to_dict() == {"stations_cm": list(plan.stations_cm), "scans_per_station": 200,
                              "beams": "centre"}


def test_the_urg_04lx_plan_spans_its_range_on_its_straight_ahead_beam():
    urg = load_sensor("urg-04lx")
    plan = plan_for_sensor(urg)
    assert plan.stations_cm == tuple(float(d) for d in range(20, 561, 20))
    assert plan.centre_beam == urg.centre_beam == 340 != urg.n_beams // 2
    plan.validate(urg.n_beams)
    assert CalibrationPlan.from_dict(plan.to_dict()) == plan
    with pytest.raises(UserError, match="centre beam 340"):
        plan.validate(91)


@pytest.mark.parametrize("name", ["lms200", "generic"])
def test_every_bundled_profile_has_a_usable_plan(name):
    spec = load_sensor(name)
    plan = plan_for_sensor(spec)
    plan.validate(spec.n_beams)
    st = np.array(plan.stations_cm)
    assert 10 <= len(st) <= 30 and np.all(np.diff(st) > 0)
    assert st[0] >= spec.min_range_cm and st[-1] <= min(spec.max_range_cm, spec.r_max_cm)


def test_the_reading_is_the_plans_centre_beam():
    r = np.arange(682, dtype=float)
    assert scan_reading_cm(r, "centre") == 341.0
    assert scan_reading_cm(r, "centre", 340) == 340.0
    plan = CalibrationPlan(stations_cm=(100.0,), scans_per_station=3, centre_beam=340)
    col = StationCollector(plan, n_beams=682)
    col.begin()
    for k in range(3):
        col.feed(Scan(k, 0.1 * k, r))
    assert col.readings_cm().tolist() == [340.0] * 3


def test_a_recorded_run_is_read_on_its_plans_centre_beam():
    plan = CalibrationPlan(stations_cm=tuple(range(100, 600, 100)), scans_per_station=12,
                           centre_beam=340)
    items = [{"event": "calibration_begin", "plan": plan.to_dict()}]
    rng = np.random.default_rng(1)
    for i, d in enumerate(plan.stations_cm):
        items.append({"event": "station_begin", "index": i, "true_cm": d})
        for k in range(12):
            r = np.full(682, 999.0)
            r[340] = d + rng.normal(0.0, 0.5)
            items.append(Scan(k, 0.1 * k, r))
        items.append({"event": "station_end", "index": i, "accepted": True})
    run = stations_from_stream(items, source="test")
    np.testing.assert_allclose(run.table.means_cm, plan.stations_cm, atol=0.6)
