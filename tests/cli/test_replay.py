"""``irmap replay``: summary, outputs, errors as one line."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from irmap_gui import cli
from irmap_gui.core.calibration import Calibration, CalibrationTable
from irmap_gui.core.corrector import PAPER_CORRECTOR
from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.spec import PB9_01
from irmap_gui.device import protocol as P
from irmap_gui.device.assembler import ScanAssembler
from irmap_gui.store.irlog import LineRecorder, LogWriter

N = 91


def robot_lines(n_scans=40, seed=0):
    """A robot turning on the spot in a round room of radius ~2 m."""
    rng = np.random.default_rng(seed)
    lines = [P.encode_identity()]
    for k in range(n_scans):
        t = 160 * k
        th = 0.08 * k
        lines.append(P.encode_odometry(t, 3300, -3300, int(math.degrees(th) * 1000), k, -k))
        ranges = np.rint(2000 + rng.normal(0, 20, N)).astype(int)
        ranges[rng.random(N) < 0.05] = 0
        lines.append(P.encode_scan(k, t, ranges.tolist()))
    return lines


@pytest.fixture
def log_path(tmp_path):
    lines = robot_lines()
    lines[10] = lines[10].replace(b"$SCAN,4,", b"$SCAN,4,9")  # a damaged frame: CRC mismatch
    lines.insert(20, b"\x07\x08 line noise\r\n")
    path = tmp_path / "run.irlog"
    with LogWriter(path, meta={"port": "test"}) as w:
        rec = LineRecorder(w)
        for k, line in enumerate(lines):
            rec.feed(line, 1000.0 + 0.08 * k)
    return path, lines


def run_cli(capsys, *argv):
    rc = cli.main(["replay", *map(str, argv)])
    out, err = capsys.readouterr()
    return rc, out, err


def test_json_summary_counts_scans_and_bad_frames(capsys, log_path):
    path, _ = log_path
    rc, out, err = run_cli(capsys, path, "--json", "--quiet")
    assert rc == 0 and err == ""
    s = json.loads(out)
    assert s["scans"] == 39 and s["mapped_scans"] == 39  # scan 4 was damaged
    assert s["bad_frames"] == 2 and s["bad_frames_by_reason"] == {"crc_mismatch": 1, "no_start": 1}
    assert s["dropped_scans"] == 1
    assert s["seconds"] > 0 and s["scans_per_s"] == pytest.approx(39 / s["seconds"])
    assert s["skipped_beams"] == s["beams_no_return"] + s["beams_invalid"] > 0


def test_human_summary(capsys, log_path):
    path, _ = log_path
    rc, out, _ = run_cli(capsys, path, "--quiet")
    assert rc == 0
    assert "scans:         39 of 39" in out
    assert "bad frames:    2 (crc_mismatch 1, no_start 1)" in out
    assert "scans/s" in out and "skipped beams:" in out


def test_map_out_holds_the_grid_of_the_live_path(capsys, log_path, tmp_path):
    path, lines = log_path
    npz_path = tmp_path / "map.npz"
    png_path = tmp_path / "map.png"
    rc, _, _ = run_cli(capsys, path, "--quiet", "--map-out", npz_path, "--png", png_path)
    assert rc == 0
    with np.load(npz_path, allow_pickle=False) as z:
        assert sorted(z.files) == ["cell_cm", "counts", "log_odds", "x0_cm", "y0_cm"]
        log_odds, counts = z["log_odds"], z["counts"]
        frame = (float(z["cell_cm"]), float(z["x0_cm"]), float(z["y0_cm"]))
    # the same bytes through decoder + assembler + mapper, without the log or replay
    dec, asm = P.FrameDecoder(), ScanAssembler(PB9_01)
    mapper = Mapper(MapperSettings(), spec=PB9_01)
    for f in dec.feed(b"".join(lines)):
        for s in asm.push(f):
            mapper.step(s.pose, s.ranges_cm, s.t_s)
    for s in asm.flush_scans():
        mapper.step(s.pose, s.ranges_cm, s.t_s)
    assert np.array_equal(log_odds, mapper.grid.log_odds)
    assert np.array_equal(counts, mapper.grid.counts)
    assert frame == (mapper.grid.cell_cm, mapper.grid.x0_cm, mapper.grid.y0_cm)
    assert counts.sum() > 0
    from PIL import Image

    with Image.open(png_path) as im:
        assert im.size == (log_odds.shape[1], log_odds.shape[0])
    # written like any file of the user's (0666 minus the umask), not mkstemp's 0600
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    assert (npz_path.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777)


def test_mapping_and_correction_options_change_the_map(capsys, log_path, tmp_path):
    path, _ = log_path
    grids = {}
    for opts in (("--mapping", "bayes"), ("--mapping", "direct"), ("--mapping", "inverse"),
                 ("--correction", "raw")):
        out = tmp_path / f"{opts[1]}.npz"
        rc, stdout, _ = run_cli(capsys, path, "--quiet", "--json", "--map-out", out, *opts)
        assert rc == 0
        s = json.loads(stdout)
        assert s[opts[0][2:]] == opts[1]
        with np.load(out, allow_pickle=False) as z:
            grids[opts[1]] = z["log_odds"]
    keys = list(grids)
    for i in range(len(keys)):
        for j in range(i + 1, len(keys)):
            assert not np.array_equal(grids[keys[i]], grids[keys[j]]), (keys[i], keys[j])


def test_calibration_file_changes_the_sensor_model(capsys, log_path, tmp_path):
    path, _ = log_path
    d = np.arange(10.0, 301.0, 10.0)
    table = CalibrationTable(d, d, 0.001 * d * d + 0.5, np.full(d.size, 200))
    cal_path = tmp_path / "cal.json"
    Calibration(PAPER_CORRECTOR, (0.001, 0.0, 0.5), table).save(cal_path)
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    assert run_cli(capsys, path, "--quiet", "--map-out", a)[0] == 0
    rc, out, _ = run_cli(capsys, path, "--quiet", "--json", "--map-out", b, "--calibration", cal_path)
    assert rc == 0 and json.loads(out)["calibration"] == str(cal_path)
    with np.load(a) as za, np.load(b) as zb:
        assert not np.array_equal(za["log_odds"], zb["log_odds"])


def test_session_output_loads_back(capsys, log_path, tmp_path):
    from irmap_gui.store.session import load_session

    path, _ = log_path
    out = tmp_path / "run.irmap"
    npz = tmp_path / "run.npz"
    assert run_cli(capsys, path, "--quiet", "--session", out, "--map-out", npz)[0] == 0
    s = load_session(out)
    with np.load(npz) as z:
        assert np.array_equal(s.log_odds, z["log_odds"])
    assert s.log_bytes == path.read_bytes() and s.scan_index == 39


def test_scans_limit(capsys, log_path):
    path, _ = log_path
    rc, out, _ = run_cli(capsys, path, "--quiet", "--json", "--scans", "10")
    assert rc == 0 and json.loads(out)["mapped_scans"] == 10


@pytest.mark.parametrize("args,match", [
    (["{tmp}/missing.irlog"], "no such log file"),
    (["{log}", "--png", "{tmp}/no/such/dir/map.png"], "does not exist"),
    (["{log}", "--map-out", "{tmp}/map.txt"], "must end in .npz"),
    (["{log}", "--alpha", "1.5"], "bad mapping settings"),
    (["{log}", "--alpha", "nan"], "finite"),
    (["{log}", "--cell-cm", "-5"], "bad mapping settings"),
    (["{log}", "--calibration", "{tmp}/missing.json"], "missing.json"),
    (["{notlog}"], "not an irlog"),
])
def test_errors_are_one_clear_line(capsys, log_path, tmp_path, args, match):
    path, _ = log_path
    notlog = tmp_path / "notlog.irlog"
    notlog.write_text("hello\n")
    argv = [a.format(tmp=tmp_path, log=path, notlog=notlog) for a in args]
    rc, out, err = run_cli(capsys, *argv, "--quiet")
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("irmap replay: error: ") and match in err


def test_torn_log_is_replayed_with_a_warning(capsys, log_path):
    path, _ = log_path
    data = path.read_bytes()
    path.write_bytes(data[:-40])
    rc, out, err = run_cli(capsys, path, "--quiet", "--json")
    assert rc == 0 and "cut off" in err and f"{path}:" in err
    assert json.loads(out)["scans"] == 38


def test_no_traceback_from_the_real_command(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "irmap_gui.cli", "replay", str(tmp_path / "x.irlog")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stderr.strip().endswith("no such log file")


def test_a_device_of_another_kind_is_reported(capsys, tmp_path):
    lines = [P.IdentityFrame("PB9-02", "9.0", 2, 181, -90000, 1000, 100).encode()]
    lines += [P.encode_scan(k, 100 * k, [1000] * 181) for k in range(5)]
    path = tmp_path / "other.irlog"
    with LogWriter(path) as w:
        for k, line in enumerate(lines):
            w.write_rx(line, 10.0 + k)
    rc, out, err = run_cli(capsys, path, "--quiet", "--json")
    assert rc == 0
    assert "protocol version 2" in err and "181 beams" in err
    s = json.loads(out)
    assert s["scans"] == 0 and s["unusable_frames"] == {"beam_mismatch": 5}


def test_png_scale_gives_k_by_k_pixels_per_cell(capsys, log_path, tmp_path):
    from PIL import Image

    path, _lines = log_path
    one, three = tmp_path / "one.png", tmp_path / "three.png"
    rc, _, err = run_cli(capsys, path, "--png", one, "--quiet")
    assert rc == 0, err
    assert run_cli(capsys, path, "--png", three, "--png-scale", 3, "--quiet")[0] == 0
    a = np.asarray(Image.open(one).convert("RGB"))
    b = np.asarray(Image.open(three).convert("RGB"))
    assert b.shape == (3 * a.shape[0], 3 * a.shape[1], 3)
    # nearest neighbour: every 3x3 block is its cell's colour
    for dr in range(3):
        for dc in range(3):
            np.testing.assert_array_equal(b[dr::3, dc::3], a)
    rc, _, err = run_cli(capsys, path, "--png", tmp_path / "zero.png", "--png-scale", 0, "--quiet")
    assert rc == 2 and "--png-scale" in err


def test_png_crop_keeps_the_observed_cells_and_a_margin(capsys, log_path, tmp_path):
    from PIL import Image

    from irmap_gui.core.region import observed_box
    from irmap_gui.core.render import unknown_rgb

    path, _lines = log_path
    whole, cut, npz = tmp_path / "whole.png", tmp_path / "cut.png", tmp_path / "map.npz"
    assert run_cli(capsys, path, "--png", whole, "--map-out", npz, "--quiet")[0] == 0
    rc, _, err = run_cli(capsys, path, "--png", cut, "--crop", "--crop-margin", 4, "--quiet")
    assert rc == 0, err
    counts = np.load(npz)["counts"]
    r0, r1, c0, c1 = observed_box(counts)
    a = np.asarray(Image.open(whole).convert("RGB"))
    b = np.asarray(Image.open(cut).convert("RGB"))
    assert a.shape[:2] == counts.shape
    r0m, c0m = max(r0 - 4, 0), max(c0 - 4, 0)
    want = a[r0m:min(r1 + 4, counts.shape[0]), c0m:min(c1 + 4, counts.shape[1])]
    np.testing.assert_array_equal(b, want)
    assert b.shape[0] < a.shape[0] or b.shape[1] < a.shape[1]
    # the margin is unknown, the observed box reaches the picture's edge less the margin
    assert (b[0] == unknown_rgb()).all() or r0m == 0
    rc, _, err = run_cli(capsys, path, "--png", tmp_path / "x.png", "--crop", "--crop-margin", -1, "--quiet")
    assert rc == 2 and "--crop-margin" in err


def test_a_replay_keeps_only_the_trajectory_of_its_mapped_scans():
    """Not every mapped Scan (~1.2 KB each): four numbers a scan for the session."""
    import tracemalloc

    from irmap_gui.core.scan import Pose, Scan
    from irmap_gui.pipeline.offline import map_scans

    from irmap_gui.core.settings import MapperSettings
    from irmap_gui.core.spec import PB9_01

    class NoMapper:
        settings, spec = MapperSettings(pose="odometry"), PB9_01

        def step(self, pose, ranges, t_s=None):
            pass

    def scans(n):
        for k in range(n):
            yield Scan(k, 0.16 * k, np.full(91, 150.0), None if k % 10 == 9 else Pose(k, 0.0, 0.0))

    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        run = map_scans(NoMapper(), scans(5000), keep_scans=False)
        kept = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert run.without_pose == 500 and len(run.trajectory) == 4500
    assert kept / 4500 < 100, f"{kept / 4500:.0f} bytes kept per mapped scan"
    t = run.trajectory_array()
    assert t.shape == (4500, 4) and t[1].tolist() == [0.16, 1.0, 0.0, 0.0]
