"""``MapperSettings.deskew``: each beam mapped in its direction at its own moment of the sweep."""

from __future__ import annotations

import math

import numpy as np
import pytest

from irmap_gui.core import numpy_fallback as nf
from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.settings import SettingsError
from irmap_gui.core.spec import PB9_01

# a square room, 4 m wide, the robot turning on the spot at its centre
CX, CY, HALF = 500.0, -500.0, 200.0
TURN_RAD_S = 1.0  # 57 deg/s: 9.2 deg over the PB9-01's 0.16 s sweep
THETA_STAMP = 0.4
PERIOD = PB9_01.scan_period_s


def _ranges(ox, oy, headings):
    """Distance (cm) from (ox, oy) inside the room to its walls along each world heading."""
    c, s = np.cos(headings), np.sin(headings)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(np.abs(c) > 1e-12, (CX + np.sign(c) * HALF - ox) / c, np.inf)
        ty = np.where(np.abs(s) > 1e-12, (CY + np.sign(s) * HALF - oy) / s, np.inf)
    return np.minimum(tx, ty)


def _scan(turning: bool):
    """The scan stamped at heading THETA_STAMP, as the virtual scanner casts it:
    measured while turning on the spot (beam 0 first, 0.16 s before the
    stamp; the sensor, 12 cm ahead of the robot's centre, swings with the
    turn) or standing still."""
    angles = PB9_01.beam_angles_rad
    frac = np.arange(PB9_01.n_beams) / (PB9_01.n_beams - 1)
    lag = PB9_01.sweep_s * (1.0 - frac) if turning else np.zeros_like(frac)
    theta = THETA_STAMP - TURN_RAD_S * lag
    mx = PB9_01.mount.x_cm
    return _ranges(CX + mx * np.cos(theta), CY + mx * np.sin(theta), theta + angles)


def _map(mapping: str, deskew: bool, turning: bool) -> Mapper:
    s = MapperSettings(mapping=mapping, correction="raw", deskew=deskew)
    m = Mapper(s, spec=PB9_01)
    before = THETA_STAMP - (TURN_RAD_S * PERIOD if turning else 0.0)
    # the previous scan, one period before: its pose starts the sweep (no returns: maps nothing)
    m.step((CX, CY, before), np.full(PB9_01.n_beams, np.nan), 10.0)
    m.step((CX, CY, THETA_STAMP), _scan(turning), 10.0 + PERIOD)
    return m


def _wall_cells(m: Mapper) -> set:
    """Occupied cells whose bearing from the sensor both scans cover (away from the scan's edges)."""
    g = m.grid
    lo = g.log_odds
    occ = lo >= m.kernel_model.hi if m.settings.mapping == "direct" else lo > 0.0
    rows, cols = np.nonzero(occ)
    x = g.x0_cm + cols * g.cell_cm
    y = g.y0_cm - rows * g.cell_cm
    sx = CX + PB9_01.mount.x_cm * math.cos(THETA_STAMP)
    sy = CY + PB9_01.mount.x_cm * math.sin(THETA_STAMP)
    bearing = np.arctan2(y - sy, x - sx) - THETA_STAMP
    bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
    keep = np.abs(bearing) < math.radians(78.0)
    return set(zip(rows[keep].tolist(), cols[keep].tolist()))


def _matched(a: set, b: set) -> float:
    """Share of ``a``'s cells with a cell of ``b`` in their 8-neighbourhood."""
    near = {(r + i, c + j) for r, c in b for i in (-1, 0, 1) for j in (-1, 0, 1)}
    return sum(cell in near for cell in a) / max(len(a), 1)


@pytest.mark.parametrize("mapping", ["bayes", "direct", "inverse"])
def test_a_scan_taken_while_turning_maps_the_walls_of_one_taken_standing_still(mapping):
    still = _wall_cells(_map(mapping, False, False))
    assert len(still) > 60
    bent = _wall_cells(_map(mapping, True, True))
    assert _matched(bent, still) == 1.0 and _matched(still, bent) == 1.0
    # without deskew the early beams' walls lie up to 9 degrees off
    raw = _wall_cells(_map(mapping, False, True))
    assert min(_matched(raw, still), _matched(still, raw)) < 0.8
    # standing still, deskew changes nothing
    assert _wall_cells(_map(mapping, True, False)) == still


def test_deskew_is_a_checked_setting_on_by_default_and_off_for_settings_saved_before_it():
    assert MapperSettings().deskew is True
    d = MapperSettings().validate().to_dict()
    assert d["deskew"] is True and MapperSettings.from_dict(d).deskew is True
    assert MapperSettings.from_dict({**d, "deskew": False}).deskew is False
    del d["deskew"]
    assert MapperSettings.from_dict(d).deskew is False
    with pytest.raises(SettingsError) as info:
        MapperSettings(deskew="yes").validate()
    assert info.value.field == "deskew"


@pytest.fixture(scope="module")
def lecture():
    from irmap_gui.store.replay import Replay
    from short_logs import SAMPLE_LOG

    # scans 90-150: the run drives, then turns on the spot
    got = [s for s in Replay(SAMPLE_LOG).iter_scans(0, 150) if s.pose is not None][90:]
    P = np.array([(s.pose.x_cm, s.pose.y_cm, s.pose.theta_rad) for s in got])
    R = np.array([s.ranges_cm for s in got])
    T = np.array([s.t_s for s in got])
    return P, R, T


def _by_steps(settings, P, R, T, split=None):
    m = Mapper(settings, spec=PB9_01)
    for k in range(len(P)):
        if k == split:
            m = m.copy()  # through get_state / set_state
        m.step(P[k], R[k], T[k])
    return m


@pytest.mark.parametrize("mapping", ["bayes", "direct", "inverse"])
def test_deskewed_runs_steps_two_threads_and_the_numpy_kernels_agree(lecture, mapping):
    P, R, T = lecture
    s = MapperSettings(mapping=mapping, deskew=True)
    want = _by_steps(s, P, R, T)
    off = _by_steps(MapperSettings(mapping=mapping, deskew=False), P, R, T)
    assert not np.array_equal(want.grid.log_odds, off.grid.log_odds)  # the lecture run turns
    for threads in (1, 2):
        m = Mapper(s, spec=PB9_01, threads=threads)
        m.run(P, R, T)
        np.testing.assert_array_equal(m.grid.log_odds, want.grid.log_odds)
    # a state taken mid-run goes on deskewing from the scan before it
    np.testing.assert_array_equal(_by_steps(s, P, R, T, split=len(P) // 2).grid.log_odds,
                                  want.grid.log_odds)
    # without time stamps the scans are one scan period apart, as in this log (to rounding)
    m = Mapper(s, spec=PB9_01)
    m.run(P, R)
    np.testing.assert_allclose(m.grid.log_odds, want.grid.log_odds, rtol=1e-9, atol=1e-9)
    nf.use_until_compiled()
    try:
        plain = _by_steps(s, P, R, T)
    finally:
        nf.compiled_ready()
    assert np.array_equal(plain.grid.counts, want.grid.counts)
    np.testing.assert_allclose(plain.grid.log_odds, want.grid.log_odds, rtol=1e-9, atol=1e-9)


def test_a_long_gap_since_the_previous_scan_is_not_deskewed():
    s = MapperSettings(correction="raw", deskew=True)
    a, b = Mapper(s, spec=PB9_01), Mapper(dataclass_replace(s, deskew=False), spec=PB9_01)
    for m in (a, b):
        m.step((CX, CY, 0.0), np.full(PB9_01.n_beams, np.nan), 0.0)
        m.step((CX, CY, THETA_STAMP), _scan(False), 5.0)
    np.testing.assert_array_equal(a.grid.log_odds, b.grid.log_odds)


def dataclass_replace(obj, **kw):
    from dataclasses import replace

    return replace(obj, **kw).validate()
