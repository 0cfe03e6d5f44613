"""``irmap export`` end to end on the committed first-version session."""

from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from irmap_gui import cli
from irmap_gui.store.session import load_session

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "session_v1.irmap"


def test_export_every_format(tmp_path, capsys):
    rc = cli.main(["export", str(FIXTURE), "--png", str(tmp_path / "m.png"),
                   "--png-gray", str(tmp_path / "g.png"), "--ros", str(tmp_path / "ros"),
                   "--mcap", str(tmp_path / "run.mcap"), "--csv", str(tmp_path / "csv"),
                   "--quiet"])
    out, err = capsys.readouterr()
    assert rc == 0 and err == ""
    listed = [Path(line) for line in out.splitlines()]
    expected = [tmp_path / "m.png", tmp_path / "g.png", tmp_path / "ros" / "map.yaml",
                tmp_path / "ros" / "map.pgm", tmp_path / "csv" / "trajectory.csv",
                tmp_path / "csv" / "scans.csv", tmp_path / "run.mcap"]
    assert listed == expected and all(p.stat().st_size > 0 for p in expected)
    s = load_session(FIXTURE)
    with Image.open(tmp_path / "g.png") as im:
        g = np.asarray(im)
    assert g.shape == s.shape
    # the greyscale map is darker where the session's map is occupied
    p = s.probability()
    assert (p > 0.9).any() and (p < 0.2).any()
    assert g[p > 0.9].max() < 26 and g[p < 0.2].min() >= 204
    meta = yaml.safe_load((tmp_path / "ros" / "map.yaml").read_text())
    assert meta["resolution"] == pytest.approx(s.cell_cm / 100)


def test_scale_mode_and_yaml_target(tmp_path, capsys):
    rc = cli.main(["export", str(FIXTURE), "--ros", str(tmp_path / "lab.yaml"),
                   "--ros-mode", "scale", "--quiet"])
    assert rc == 0
    meta = yaml.safe_load((tmp_path / "lab.yaml").read_text())
    assert meta["mode"] == "scale" and meta["image"] == "lab.png"


def test_errors_are_one_line(tmp_path, capsys):
    assert cli.main(["export", str(FIXTURE)]) == 2
    assert "nothing to export" in capsys.readouterr().err
    bad = tmp_path / "cut.irmap"
    bad.write_bytes(FIXTURE.read_bytes()[:5000])
    assert cli.main(["export", str(bad), "--png", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err and "--recover-log" in err
    assert not (tmp_path / "x.png").exists()
    assert cli.main(["export", str(FIXTURE), "--png", str(tmp_path / "no" / "x.png"),
                     "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_recover_log_from_truncated_session(tmp_path, capsys):
    s = load_session(FIXTURE)
    bad = tmp_path / "cut.irmap"
    bad.write_bytes(FIXTURE.read_bytes()[:8000])
    rc = cli.main(["export", str(bad), "--recover-log", str(tmp_path / "saved.irlog")])
    out, err = capsys.readouterr()
    assert rc == 0 and "up to the damage" in out and "cut short" in err
    got = (tmp_path / "saved.irlog").read_bytes()
    assert got and s.log_bytes.startswith(got) and got.endswith(b"\n")


def test_crop_moves_the_ros_origin(tmp_path, capsys):
    s = load_session(FIXTURE)
    assert cli.main(["export", str(FIXTURE), "--ros", str(tmp_path / "ros"), "--crop", "--crop-margin", "0",
                     "--png", str(tmp_path / "m.png"), "--quiet"]) == 0
    r0, r1, c0, c1 = s.observed_bounds(0)
    meta = yaml.safe_load((tmp_path / "ros" / "map.yaml").read_text())
    assert meta["origin"][0] == pytest.approx((s.x0_cm + c0 * s.cell_cm - s.cell_cm / 2) / 100)
    assert meta["origin"][1] == pytest.approx(
        (s.y0_cm - (r1 - 1) * s.cell_cm - s.cell_cm / 2) / 100)
    with Image.open(tmp_path / "m.png") as im:
        assert im.size == (c1 - c0, r1 - r0)


def test_png_scale_repeats_each_cell(tmp_path, capsys):
    s = load_session(FIXTURE)
    assert cli.main(["export", str(FIXTURE), "--png", str(tmp_path / "m.png"),
                     "--png-gray", str(tmp_path / "g.png"), "--png-scale", "3",
                     "--crop", "--quiet"]) == 0
    r0, r1, c0, c1 = s.observed_bounds(10)
    with Image.open(tmp_path / "g.png") as im:
        g = np.asarray(im)
    assert g.shape == (3 * (r1 - r0), 3 * (c1 - c0))
    from irmap_gui.core.render import render_map_gray
    np.testing.assert_array_equal(g[::3, ::3], render_map_gray(s.probability()[r0:r1, c0:c1]))
    np.testing.assert_array_equal(g[2::3, 2::3], g[::3, ::3])
    assert cli.main(["export", str(FIXTURE), "--png", str(tmp_path / "x.png"),
                     "--png-scale", "0"]) == 2
    assert "1-64" in capsys.readouterr().err


def test_two_formats_on_one_file_are_refused_by_name(tmp_path, capsys):
    target = tmp_path / "map.png"
    assert cli.main(["export", str(FIXTURE), "--png", str(target),
                     "--png-gray", str(tmp_path / "." / "map.png"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "PNG" in err and "greyscale PNG" in err and str(target) in err
    assert not target.exists()
