"""ScanView: beams in the sensor frame, lost beams, limits, the range plot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from irmap_gui.core.corrector import PAPER_CORRECTOR
from irmap_gui.core.spec import PB9_01
from irmap_gui.ui.scan_view import ScanView, sensor_to_screen


@pytest.fixture
def view(qtbot):
    v = ScanView()
    qtbot.addWidget(v)
    v.resize(640, 480)
    v.show()
    qtbot.waitExposed(v)
    return v


def scatter_xy(item) -> np.ndarray:
    x, y = item.getData()
    return np.column_stack([x, y]) if x is not None else np.zeros((0, 2))


def a_scan(n_lost_idx=(3, 4, 5, 60, 61)):
    angles = PB9_01.beam_angles_rad
    raw = np.linspace(40.0, 280.0, angles.size)
    raw[list(n_lost_idx)] = np.nan
    corrected = PAPER_CORRECTOR.correct_cm(raw)
    return raw, corrected, angles


def test_forward_is_up_and_left_is_left():
    xy = sensor_to_screen([100.0, 50.0, 80.0], [0.0, math.pi / 2, -math.pi / 2])
    np.testing.assert_allclose(xy, [[0.0, 100.0], [-50.0, 0.0], [80.0, 0.0]], atol=1e-12)


def test_draws_every_return_and_marks_lost_beams(view):
    raw, corrected, angles = a_scan()
    view.set_scan(raw, corrected, angles, min_cm=10.0, max_cm=300.0)
    ok = np.isfinite(raw)
    assert view.n_beams == 91 and view.n_lost == 5

    raw_xy = scatter_xy(view.raw_scatter)
    assert raw_xy.shape == (86, 2)
    # a brute-force transcription of the top view: x = -r sin a, y = r cos a
    expect = np.array([(-r * math.sin(a), r * math.cos(a)) for r, a in zip(raw[ok], angles[ok])])
    np.testing.assert_allclose(raw_xy, expect, atol=1e-9)
    corr_xy = scatter_xy(view.corrected_scatter)
    assert corr_xy.shape == (86, 2)
    np.testing.assert_allclose(np.hypot(*corr_xy.T), corrected[ok], atol=1e-9)

    crosses = scatter_xy(view.lost_crosses)
    assert crosses.shape == (5, 2)
    np.testing.assert_allclose(np.hypot(*crosses.T), 300.0)
    np.testing.assert_allclose(np.arctan2(-crosses[:, 0], crosses[:, 1]), angles[~ok], atol=1e-12)
    rx, ry = view.lost_rays.getData()
    assert len(rx) == 10  # one segment (two points) per lost beam
    np.testing.assert_allclose(np.hypot(rx[0::2], ry[0::2]), 10.0)
    np.testing.assert_allclose(np.hypot(rx[1::2], ry[1::2]), 300.0)
    assert "5 lost" in view.status_text
    assert view.polar.titleLabel.text == view.status_text

    # the range tab shows the same beams
    x, y = view.raw_range.getData()
    np.testing.assert_allclose(x, np.degrees(angles))
    np.testing.assert_array_equal(np.isnan(y), ~ok)
    lx, ly = view.lost_range.getData()
    np.testing.assert_allclose(lx, np.degrees(angles[~ok]))
    cx, cy = view.correction_curve.getData()
    np.testing.assert_allclose(cy[ok], (corrected - raw)[ok])


def test_limits_are_arcs_at_min_and_max(view):
    raw, corrected, angles = a_scan()
    view.set_scan(raw, corrected, angles, min_cm=20.0, max_cm=250.0)
    x, y = view.limit_curve.getData()
    r = np.hypot(x, y)
    r = r[np.isfinite(r)]
    # two arcs (64 points each) and two edge lines between them
    assert np.sum(np.isclose(r, 20.0)) >= 64 and np.sum(np.isclose(r, 250.0)) >= 64
    assert r.min() == pytest.approx(20.0) and r.max() == pytest.approx(250.0)
    a = np.arctan2(-x, y)
    a = a[np.isfinite(a)]
    assert a.min() == pytest.approx(angles.min()) and a.max() == pytest.approx(angles.max())
    assert view.max_line.value() == 250.0 and view.min_line.value() == 20.0
    assert view.polar.getViewBox().state["aspectLocked"] == 1.0
    labels = [lbl.toPlainText() for lbl in view.ring_labels]
    assert "250 cm" in labels


def test_beyond_range_corrected_readings_are_counted(view):
    angles = np.radians([-10.0, 0.0, 10.0])
    view.set_scan([100.0, 290.0, np.nan], [98.0, 305.0, np.nan], angles)
    assert view.n_lost == 1 and view.n_beyond == 1
    assert "1 ≥ 300 cm" in view.status_text


def test_raw_only_scan(view):
    raw, _corrected, angles = a_scan(())
    view.set_scan(raw, None, angles)
    assert scatter_xy(view.raw_scatter).shape == (91, 2)
    assert scatter_xy(view.corrected_scatter).shape == (0, 2)
    assert view.n_lost == 0 and scatter_xy(view.lost_crosses).shape == (0, 2)


def test_the_legend_names_the_correction_that_was_applied(view):
    def legend():
        return [label.text for _sample, label in view.polar_legend.items]

    raw, corrected, angles = a_scan(())
    view.set_scan(raw, corrected, angles)
    assert "NN-corrected" in legend()
    view.set_scan(raw, raw, angles, correction="raw")
    assert "NN-corrected" not in legend() and "as mapped (raw)" in legend()
    view.set_scan(raw, corrected, angles, correction="nn")
    assert "NN-corrected" in legend()


def test_clear_removes_the_scan(view):
    raw, corrected, angles = a_scan()
    view.set_scan(raw, corrected, angles)
    view.clear()
    assert scatter_xy(view.raw_scatter).shape == (0, 2)
    assert view.n_lost == 0 and view.status_text == ""


@pytest.mark.parametrize("kwargs, message", [
    (dict(raw_cm=np.zeros(90)), "raw_cm has 90 beams but angles_rad has 91"),
    (dict(corrected_cm=np.zeros((91, 2))), "corrected_cm must be a 1-D array"),
    (dict(min_cm=300.0, max_cm=10.0), "need 0 <= min_cm < max_cm"),
    (dict(angles_rad=np.full(91, np.nan)), "angles_rad must be finite"),
])
def test_bad_input_is_refused_with_a_message(view, kwargs, message):
    args = dict(raw_cm=np.zeros(91), corrected_cm=np.zeros(91), angles_rad=PB9_01.beam_angles_rad)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        view.set_scan(**args)


def test_colours_follow_a_dark_palette(view):
    from PySide6 import QtGui

    light = view.raw_scatter.opts["brush"].color().getRgb()[:3]
    pal = view.palette()
    pal.setColor(QtGui.QPalette.ColorRole.Base, QtGui.QColor(25, 25, 28))
    pal.setColor(QtGui.QPalette.ColorRole.WindowText, QtGui.QColor(235, 235, 235))
    view.setPalette(pal)
    dark = view.raw_scatter.opts["brush"].color().getRgb()[:3]
    assert dark != light
    # the dark set is the lighter one: readable on a dark background
    assert sum(dark) > sum(light)
    assert view.polar_widget.backgroundBrush().color().lightnessF() < 0.2


def test_hovering_a_beam_reads_it_out(view, qtbot):
    from PySide6 import QtCore

    raw, corrected, angles = a_scan()
    view.set_scan(raw, corrected, angles)
    qtbot.waitUntil(lambda: view.polar.getViewBox().width() > 100, timeout=3000)
    # the mouse over beam 60 (lost) and beam 20, in the top view
    vb = view.polar.getViewBox()
    for i in (20, 60):
        QtCore.QCoreApplication.processEvents()  # pending layout first
        a = angles[i]
        scene = vb.mapViewToScene(pg_point(-150.0 * math.sin(a), 150.0 * math.cos(a)))
        pos = view.polar_widget.mapFromScene(scene)
        qtbot.mouseMove(view.polar_widget.viewport(), pos)
        qtbot.waitUntil(lambda i=i: view.beam_label.text().startswith(f"beam {i} "), timeout=3000)
    assert "no return" in view.beam_label.text()          # beam 60 was lost
    # the hovered beam is marked: a ray in the top view, a line in the range tab
    rx, ry = view.beam_ray.getData()
    assert math.atan2(-rx[1], ry[1]) == pytest.approx(angles[60])
    assert view.beam_line.value() == pytest.approx(math.degrees(angles[60]))
    # a new scan under a resting mouse: the read-out shows the new reading
    raw2 = raw.copy()
    raw2[60] = 123.0
    view.set_scan(raw2, PAPER_CORRECTOR.correct_cm(raw2), angles)
    assert "raw  123.0 cm" in view.beam_label.text()
    QtCore.QCoreApplication.sendEvent(view.polar_widget.viewport(), QtCore.QEvent(QtCore.QEvent.Type.Leave))
    assert view.beam_label.text() == "" and not view.beam_line.isVisible()
    assert view.beam_at_angle(angles[20] + 0.001) == 20
    text = view.beam_text(20)
    assert f"raw {raw[20]:6.1f} cm" in text and f"corrected {corrected[20]:6.1f} cm" in text


def pg_point(x, y):
    from PySide6 import QtCore

    return QtCore.QPointF(x, y)


def test_empty_and_all_lost_scans(view):
    view.set_scan([], [], [])
    assert view.n_beams == 0 and view.n_lost == 0
    angles = PB9_01.beam_angles_rad
    view.set_scan(np.full(91, np.nan), np.full(91, np.nan), angles)
    assert view.n_lost == 91 and scatter_xy(view.raw_scatter).shape == (0, 2)
    assert scatter_xy(view.lost_crosses).shape == (91, 2)
    assert "91 lost" in view.status_text
    view.grab()
