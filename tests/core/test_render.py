"""Map rendering: colour map ordering, unknown distinct, orientation, PNG files."""

import numpy as np
import pytest
from PIL import Image, ImageCms

from irmap_gui.core import render


def _to_lab(rgb_u8):
    """(N, 3) sRGB uint8 -> (N, 3) CIELAB with Pillow's LittleCMS (independent)."""
    t = ImageCms.buildTransformFromOpenProfiles(
        ImageCms.createProfile("sRGB"), ImageCms.createProfile("LAB"), "RGB", "LAB")
    im = Image.fromarray(np.asarray(rgb_u8, np.uint8).reshape(1, -1, 3), "RGB")
    out = np.asarray(ImageCms.applyTransform(im, t)).reshape(-1, 3).astype(float)
    L = out[:, 0] * 100.0 / 255.0
    ab = np.where(out[:, 1:] > 127, out[:, 1:] - 256, out[:, 1:])  # signed bytes
    return np.column_stack([L, ab])


def _luminance(rgb_u8):
    """WCAG relative luminance of sRGB colours, transcribed from the standard."""
    c = np.asarray(rgb_u8, float) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return lin @ np.array([0.2126, 0.7152, 0.0722])


def test_lut_matches_its_lab_control_points():
    lut = render.colormap_lut("irmap")
    assert lut.shape == (256, 3) and lut.dtype == np.uint8
    pts = np.array(render.IRMAP_LAB_CONTROL_POINTS)
    rgb = lut[np.rint(pts[:, 0] * 255).astype(int)]
    lab = _to_lab(rgb)
    # LittleCMS uses D50 with chromatic adaptation, we use D65: a few units apart
    np.testing.assert_allclose(lab[:, 0], pts[:, 1], atol=2.0)
    np.testing.assert_allclose(lab[:, 1:], pts[:, 2:], atol=5.0)


def test_lightness_falls_monotonically_free_to_occupied():
    y = _luminance(render.colormap_lut("irmap"))
    # 8-bit colours repeat now and then where the ramp is shallow: never lighter,
    # and strictly darker over every four steps
    assert np.all(np.diff(y) <= 0), "no step towards occupied may be lighter"
    assert np.all(y[4:] < y[:-4])
    assert y[0] > 0.9 and y[-1] < 0.03


def test_unknown_is_distinct_from_free_and_occupied():
    lut = render.colormap_lut("irmap")
    lab = _to_lab(lut[[0, 89, 128, 166, 255]])  # free, p=0.35, unknown, p=0.65, occupied
    chroma = np.hypot(lab[:, 1], lab[:, 2])
    # the unknown colour carries a hue the confident classes lack
    assert chroma[2] > 15 and chroma[0] < 6 and chroma[4] < 6
    de = lambda i, j: float(np.linalg.norm(lab[i] - lab[j]))
    assert de(2, 0) > 30 and de(2, 4) > 40
    # the class boundaries of irmap evaluate are also visibly apart from unknown
    assert de(2, 1) > 12 and de(2, 3) > 12
    assert render.unknown_rgb() == tuple(int(v) for v in lut[128])


def test_render_rgb_values_and_never_observed_cells():
    prob = np.array([[0.0, 0.5, 1.0], [0.2, 0.9, np.nan]])
    counts = np.array([[3, 0, 5], [0, 1, 0]], np.uint32)
    lut = render.colormap_lut("irmap")
    rgb = render.render_map_rgb(prob)
    assert rgb.shape == (2, 3, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb[0, 0], lut[0])
    np.testing.assert_array_equal(rgb[0, 2], lut[255])
    np.testing.assert_array_equal(rgb[1, 0], lut[51])
    np.testing.assert_array_equal(rgb[1, 2], lut[128])  # NaN -> unknown
    with_counts = render.render_map_rgb(prob, counts)
    unk = np.array(render.unknown_rgb())
    np.testing.assert_array_equal(with_counts[1, 0], unk)  # p = 0.2 but never observed
    np.testing.assert_array_equal(with_counts[0, 0], lut[0])
    np.testing.assert_array_equal(with_counts[1, 1], lut[230])


def test_render_does_not_mutate_input_and_checks_shapes():
    prob = np.full((4, 5), 0.3)
    before = prob.copy()
    render.render_map_rgb(prob, np.ones((4, 5)))
    np.testing.assert_array_equal(prob, before)
    with pytest.raises(ValueError, match="shape"):
        render.render_map_rgb(prob, np.ones((5, 4)))
    with pytest.raises(ValueError, match="2-D"):
        render.render_map_rgb(np.zeros(5))
    with pytest.raises(ValueError, match="unknown colour map"):
        render.render_map_rgb(prob, colormap="jet")


def test_gray_values():
    prob = np.array([[0.0, 0.5, 1.0, 0.25, np.nan, 1.7]])
    g = render.render_map_gray(prob)
    assert g.dtype == np.uint8
    assert g.tolist() == [[255, render.GRAY_UNKNOWN, 0, 191, render.GRAY_UNKNOWN, 0]]


def test_png_round_trip_keeps_row_zero_on_top(tmp_path):
    # an obstacle in the top-left cell (row 0 = largest y) must be the top-left pixel
    prob = np.full((6, 8), 0.05)
    prob[0, 0] = 0.99
    path = tmp_path / "map.png"
    render.save_png(path, render.render_map_rgb(prob))
    with Image.open(path) as im:
        assert im.size == (8, 6) and im.mode == "RGB"
        a = np.asarray(im)
    assert _luminance(a[0, 0]) < 0.05 and _luminance(a[-1, -1]) > 0.8
    gpath = tmp_path / "gray.png"
    render.save_png(gpath, render.render_map_gray(prob))
    with Image.open(gpath) as im:
        assert im.mode == "L"
        np.testing.assert_array_equal(np.asarray(im), render.render_map_gray(prob))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gray.png", "map.png"]


def test_save_png_failure_leaves_old_file_and_no_temp(tmp_path):
    path = tmp_path / "map.png"
    render.save_png(path, np.zeros((2, 2), np.uint8))
    old = path.read_bytes()
    with pytest.raises(ValueError):
        render.save_png(path, np.zeros((2, 2), np.float32))
    assert path.read_bytes() == old
    with pytest.raises(OSError):
        render.save_png(tmp_path / "missing" / "x.png", np.zeros((2, 2), np.uint8))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.png"]


def test_save_png_gets_the_permissions_of_a_plain_file(tmp_path):
    # the temporary file is created 0600; the PNG must end up like any file the
    # user writes (0666 minus the umask), as the other exports do
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    path = render.save_png(tmp_path / "map.png", np.zeros((2, 2), np.uint8))
    assert path == tmp_path / "map.png"
    assert (path.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777)
