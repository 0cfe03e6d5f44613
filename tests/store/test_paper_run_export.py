"""The bundled paper run, exported as a ROS map, shows the room the right way up and to scale.

The map of ``sample_logs/lecture_room.irlog`` goes through a session file and
the ROS export; the map is then read back under nav2's rules
(:func:`test_export_ros.nav2_load`), every occupied pixel is placed in the
world by the YAML's origin and resolution, and compared with the world's
ground truth (``lecture_room.truth.npz``), whose frame is its own.
"""

from pathlib import Path

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.spec import PB9_01
from irmap_gui.device.world import GroundTruth
from irmap_gui.store import export_ros, session as S
from test_export_ros import OCC, nav2_cell_centre_m, nav2_load

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"
LOG = SAMPLES / "lecture_room.irlog"
TRUTH = SAMPLES / "lecture_room.truth.npz"


@pytest.fixture(scope="module")
def paper_session(tmp_path_factory):
    scans, problems = S.scans_from_log(LOG.read_bytes())
    assert not problems and len(scans) == 635
    mapper = Mapper(MapperSettings(), spec=PB9_01)
    mapped = [s for s in scans if s.pose is not None]
    for s in mapped:
        mapper.step(s.pose, s.ranges_cm)
    session = S.session_from_run(LOG, mapper, mapped, notes="paper run")
    path = tmp_path_factory.mktemp("paper") / "paper.irmap"
    S.save_session(path, session)
    return S.load_session(path)


def _near(mask, rows, cols, radius=1):
    """mask dilated by `radius` cells, sampled at (rows, cols); outside counts as False."""
    h, w = mask.shape
    hit = np.zeros(len(rows), bool)
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            r, c = rows + dr, cols + dc
            ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            hit[ok] |= mask[r[ok], c[ok]]
    return hit


def _occupied_world_points(yaml_path):
    grid_up, meta = nav2_load(yaml_path)
    rows_up, cols = np.nonzero(grid_up == OCC)
    xm, ym = nav2_cell_centre_m(meta, rows_up, cols)
    return xm * 100.0, ym * 100.0


def _truth_cells(truth, x_cm, y_cm):
    col = np.floor((x_cm - truth.x0_cm) / truth.cell_cm + 0.5).astype(int)
    row = np.floor((truth.y0_cm - y_cm) / truth.cell_cm + 0.5).astype(int)
    return row, col


def test_ros_map_of_the_paper_run_matches_the_room(paper_session, tmp_path):
    truth = GroundTruth.load(TRUTH)
    yml, img = export_ros.export_session_ros(tmp_path / "ros", paper_session)
    x_cm, y_cm = _occupied_world_points(yml)
    assert len(x_cm) > 300
    row, col = _truth_cells(truth, x_cm, y_cm)
    precision = _near(truth.occupied, row, col).mean()
    # occupied pixels land on the room's walls and obstacles (within a cell)
    print(f"paper run ROS map: precision {precision:.3f}")
    assert precision > 0.9, precision
    # and the walls the robot could see are there
    obs_r, obs_c = np.nonzero(truth.observable)
    ros_mask = np.zeros(truth.shape, bool)
    ok = (row >= 0) & (row < truth.shape[0]) & (col >= 0) & (col < truth.shape[1])
    ros_mask[row[ok], col[ok]] = True
    recall = _near(ros_mask, obs_r, obs_c).mean()
    print(f"paper run ROS map: recall {recall:.3f}")
    assert recall > 0.6, recall
    # the same check on the map turned upside down or mis-scaled fails: it can tell
    h = paper_session.shape[0]
    y_flipped = 2 * (paper_session.y0_cm - (h - 1) * paper_session.cell_cm / 2) - y_cm
    assert _near(truth.occupied, *_truth_cells(truth, x_cm, y_flipped)).mean() < 0.5
    assert _near(truth.occupied, *_truth_cells(truth, x_cm * 1.1, y_cm * 1.1)).mean() < 0.5


def test_cropped_ros_map_keeps_every_cell_in_place(paper_session, tmp_path):
    truth = GroundTruth.load(TRUTH)
    cropped = paper_session.cropped(10)
    assert cropped.shape[0] < paper_session.shape[0] and cropped.shape[1] < paper_session.shape[1]
    yml, _ = export_ros.export_session_ros(tmp_path / "ros", cropped)
    x_cm, y_cm = _occupied_world_points(yml)
    assert _near(truth.occupied, *_truth_cells(truth, x_cm, y_cm)).mean() > 0.9
    # the same occupied world points as the whole map's export
    yml_full, _ = export_ros.export_session_ros(tmp_path / "full", paper_session)
    xf, yf = _occupied_world_points(yml_full)
    key = lambda x, y: set(zip(np.rint(x * 10).astype(int), np.rint(y * 10).astype(int)))
    assert key(x_cm, y_cm) == key(xf, yf)


def test_paper_run_box_a_and_start_pose_in_ros_pixels(paper_session, tmp_path):
    """Hand-checkable points: box A centred at (870, -580) cm, the start pose (330, -330)."""
    yml, img = export_ros.export_session_ros(tmp_path / "ros", paper_session)
    grid_up, meta = nav2_load(yml)
    res = meta["resolution"]
    ox, oy, _ = meta["origin"]
    assert (res, ox, oy) == (0.05, -0.025, -17.525)

    def pixel(x_cm, y_cm):  # image row 0 is the top: row = height - 1 - row_up
        col = int((x_cm / 100 - ox) // res)
        row_up = int((y_cm / 100 - oy) // res)
        return grid_up.shape[0] - 1 - row_up, col

    from PIL import Image
    with Image.open(img) as im:
        a = np.asarray(im)
    r, c = pixel(870.0, -580.0)
    assert (r, c) == (116, 174)
    # box A is 60 cm across: its outline is occupied around its centre pixel
    ring = a[r - 7:r + 8, c - 7:c + 8]
    assert (ring == 0).sum() > 10
    r0, c0 = pixel(330.0, -330.0)
    assert (r0, c0) == (66, 66) and a[r0, c0] == 254  # the robot stood there: free
