"""ROS map_server / nav2 export, read back by PyYAML + Pillow under nav2's rules."""

import numpy as np
import pytest
import yaml
from PIL import Image

from irmap_gui.store import export_ros as R

FREE, OCC, UNKNOWN = 0, 100, -1


def nav2_load(yaml_path):
    """An independent transcription of nav2_map_server's map_io loadMapFromFile.

    Returns (occupancy (rows bottom-up, as nav2's OccupancyGrid data), meta).
    nav2 reads image row 0 as the top of the map: OccupancyGrid row
    ``height - 1 - j`` is image row j.
    """
    meta = yaml.safe_load(yaml_path.read_text())
    for key in ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"):
        assert key in meta, key
    mode = meta.get("mode", "trinary")
    with Image.open(yaml_path.parent / meta["image"]) as im:
        has_alpha = im.mode in ("LA", "RGBA")
        rgba = np.asarray(im.convert("RGBA"), dtype=float)
    shade = rgba[..., :3].mean(axis=2) / 255.0
    occ = shade if meta["negate"] else 1.0 - shade
    out = np.full(shade.shape, UNKNOWN, np.int16)
    if mode == "trinary":
        out[occ > meta["occupied_thresh"]] = OCC
        out[occ < meta["free_thresh"]] = FREE
    elif mode == "scale":
        known = (rgba[..., 3] == 255) if has_alpha else np.ones(shade.shape, bool)
        mid = np.rint((occ - meta["free_thresh"]) / (meta["occupied_thresh"] - meta["free_thresh"]) * 100)
        out = np.where(occ > meta["occupied_thresh"], OCC, np.where(occ < meta["free_thresh"], FREE, mid))
        out = np.where(known, out, UNKNOWN).astype(np.int16)
    else:
        raise AssertionError(mode)
    return out[::-1], meta  # bottom-up, like nav_msgs/OccupancyGrid.data


def nav2_cell_centre_m(meta, row_up, col):
    """World point (m) of OccupancyGrid cell (row_up from the bottom, col), as ROS defines it."""
    res = meta["resolution"]
    ox, oy, _ = meta["origin"]
    return ox + (col + 0.5) * res, oy + (row_up + 0.5) * res


def _map(h=9, w=13):
    prob = np.full((h, w), 0.5)
    prob[:, 0] = 0.95          # left wall
    prob[0, :] = 0.9           # top wall: row 0 is the largest y
    prob[3:6, 4:10] = 0.1      # free floor
    prob[4, 5] = 0.35          # boundary: free (p <= 0.35)
    prob[4, 6] = 0.65          # boundary: occupied (p >= 0.65)
    prob[4, 7] = 0.36          # just not free
    prob[4, 8] = 0.64          # just not occupied
    counts = np.where(prob == 0.5, 0, 3).astype(np.uint32)
    counts[7, 11] = 0          # observed-looking p but never observed
    prob[7, 11] = 0.05
    return prob, counts


def _expected_class(prob, counts):
    cls = np.full(prob.shape, UNKNOWN)
    cls[prob <= 0.35] = FREE
    cls[prob >= 0.65] = OCC
    cls[counts == 0] = UNKNOWN
    return cls


def test_trinary_round_trip_through_nav2_rules(tmp_path):
    prob, counts = _map()
    cell, x0, y0 = 5.0, 100.0, -40.0
    yml, img = R.export_ros(tmp_path / "out", prob, cell, x0, y0, counts=counts)
    assert yml == tmp_path / "out" / "map.yaml" and img.suffix == ".pgm"
    assert img.read_bytes().startswith(b"P5\n")
    grid_up, meta = nav2_load(yml)
    assert meta["mode"] == "trinary" and meta["negate"] == 0
    assert meta["free_thresh"] == 0.196 and meta["occupied_thresh"] == 0.65
    assert meta["resolution"] == pytest.approx(0.05, abs=1e-15)
    h, w = prob.shape
    # which world point is each pixel: nav2 cell (row_up, col) <-> our (h-1-row_up, col)
    for i, j in [(0, 0), (h - 1, 0), (0, w - 1), (4, 6), (h - 1, w - 1)]:
        xm, ym = nav2_cell_centre_m(meta, h - 1 - i, j)
        assert xm * 100 == pytest.approx(x0 + j * cell, abs=1e-9)
        assert ym * 100 == pytest.approx(y0 - i * cell, abs=1e-9)
    np.testing.assert_array_equal(grid_up[::-1], _expected_class(prob, counts))
    # the wall on row 0 (largest y) is at the top of the image
    with Image.open(img) as im:
        a = np.asarray(im)
    assert (a[0] == 0).all() and a.shape == prob.shape
    assert set(np.unique(a)) <= {0, 205, 254}


def test_origin_is_lower_left_corner_of_lower_left_cell(tmp_path):
    prob = np.full((351, 351), 0.5)
    yml, _ = R.export_ros(tmp_path / "m.yaml", prob, 5.0, 0.0, 0.0)
    meta = yaml.safe_load(yml.read_text())
    # default grid: x spans -2.5..1752.5 cm, y spans -1752.5..2.5 cm
    assert meta["origin"] == pytest.approx([-0.025, -17.525, 0.0], abs=1e-12)
    assert meta["image"] == "m.pgm" and (tmp_path / "m.pgm").exists()


def test_scale_mode_marks_unknown_through_alpha(tmp_path):
    prob, counts = _map()
    yml, img = R.export_ros(tmp_path, prob, 5.0, 0.0, 0.0, counts=counts, mode="scale")
    assert img.suffix == ".png"
    with Image.open(img) as im:
        assert im.mode == "LA"
    grid_up, meta = nav2_load(yml)
    assert meta["mode"] == "scale"
    got = grid_up[::-1]
    unknown = counts == 0
    assert (got[unknown] == UNKNOWN).all()
    assert (got[~unknown] != UNKNOWN).all()
    assert (got[(prob >= 0.66) & ~unknown] == OCC).all()
    assert (got[(prob < 0.19) & ~unknown] == FREE).all()
    # in between, nav2 scales linearly: p = 0.5 reads back as about 50 / 100
    occ = 1 - np.rint(255 * (1 - 0.36)) / 255
    assert got[4, 7] == np.rint((occ - 0.196) / (0.65 - 0.196) * 100)


def test_pixel_205_is_unknown_only_with_map_savers_free_thresh():
    # why 0.196: unknown pixels would come back as free with 0.25
    occ_205 = (255 - R.PIXEL_UNKNOWN) / 255
    assert R.FREE_THRESH < occ_205 < R.OCCUPIED_THRESH
    assert occ_205 < 0.25
    assert (255 - R.PIXEL_FREE) / 255 < R.FREE_THRESH
    assert (255 - R.PIXEL_OCCUPIED) / 255 > R.OCCUPIED_THRESH


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        R.export_ros(tmp_path, np.zeros((2, 2)), 5.0, 0, 0, mode="raw")
    with pytest.raises(ValueError, match="counts shape"):
        R.export_ros(tmp_path, np.zeros((2, 2)), 5.0, 0, 0, counts=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="cell size"):
        R.export_ros(tmp_path, np.zeros((2, 2)), 0.0, 0, 0)
    assert list(tmp_path.iterdir()) == []


from hypothesis import given, settings as hsettings, strategies as st  # noqa: E402


@hsettings(max_examples=25, deadline=None)
@given(h=st.integers(1, 25), w=st.integers(1, 25), cell=st.sampled_from([2.0, 5.0, 10.0]),
       x0=st.floats(-3000, 3000, allow_nan=False), y0=st.floats(-3000, 3000, allow_nan=False),
       seed=st.integers(0, 2**16), mode=st.sampled_from(["trinary", "scale"]))
def test_any_grid_frame_places_every_pixel(tmp_path_factory, h, w, cell, x0, y0, seed, mode):
    rng = np.random.default_rng(seed)
    prob = rng.choice([0.02, 0.2, 0.5, 0.8, 0.98], size=(h, w))
    counts = np.where(prob == 0.5, 0, 1).astype(np.uint32)
    yml, _ = R.export_ros(tmp_path_factory.mktemp("ros") / "m.yaml", prob, cell, x0, y0,
                          counts=counts, mode=mode)
    grid_up, meta = nav2_load(yml)
    assert grid_up.shape == (h, w)
    got = grid_up[::-1]
    if mode == "trinary":
        assert ((got == OCC) == (prob >= 0.65)).all()
        assert ((got == FREE) == (prob <= 0.35)).all()
        assert ((got == UNKNOWN) == (prob == 0.5)).all()
    else:  # nav2 grades what lies between its thresholds; alpha alone marks unknown
        assert ((got == UNKNOWN) == (counts == 0)).all()
        assert ((got == OCC) == (prob >= 0.8)).all()
        assert ((got == FREE) == (prob <= 0.02)).all()
    i, j = rng.integers(0, h), rng.integers(0, w)
    xm, ym = nav2_cell_centre_m(meta, h - 1 - i, j)
    assert xm * 100 == pytest.approx(x0 + j * cell, abs=1e-6)
    assert ym * 100 == pytest.approx(y0 - i * cell, abs=1e-6)


def test_target_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "taken"
    f.write_text("x")
    with pytest.raises(NotADirectoryError, match="taken is a file"):
        R.export_ros(f, np.zeros((2, 2)), 5.0, 0, 0)
    assert f.read_text() == "x"
