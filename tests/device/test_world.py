"""Worlds: loading and validation, ray casting, ground-truth rasterising."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from irmap_gui.core.scan import Pose
from irmap_gui.core.spec import PB9_01
from irmap_gui.device.world import (
    GroundTruth,
    World,
    beam_directions,
    cast_rays,
    ground_truth,
    observed_truth,
    points_in_polygon,
    sensor_pose,
)
from irmap_gui.errors import FormatError


def _world(**extra):
    d = {"format": "irmap-world", "version": 1, "name": "t",
         "walls": [{"points": [[0, 0], [400, 0], [400, -400], [0, -400]], "closed": True}]}
    d.update(extra)
    return d


# -- loading ----------------------------------------------------------------
def test_bundled_worlds_load_and_describe_the_paper_experiment():
    room = World.load("lecture_room")
    assert room.scans == 635
    assert (room.start_pose.x_cm, room.start_pose.y_cm) == (330.0, -330.0)
    assert {"A", "B", "C", "room", "interior"} <= set(room.regions)
    xmin, xmax, ymin, ymax = room.bounds_cm()
    assert 0 <= xmin and xmax <= 1750 and -1750 <= ymin and ymax <= 0  # inside the paper's global map
    assert room.glossy.any()  # cabinet B
    # the start pose lies in region C, box A's centre in A, the glossy edges in B
    assert points_in_polygon(np.array([330.0]), np.array([-330.0]), room.regions["C"])[0]
    g = room.segments[room.glossy]
    mid = (g[:, :2] + g[:, 2:]) / 2
    assert points_in_polygon(mid[:, 0], mid[:, 1], room.regions["B"]).all()
    rig = World.load("calibration_rig")
    assert rig.plate is not None and rig.path == ()


@pytest.mark.parametrize("change, field", [
    ({"format": "something"}, "format"),
    ({"version": 2}, "version"),
    ({"walls": [{"points": [[0, 0]]}]}, r"walls\[0\]\.points"),
    ({"walls": [{"points": [[0, 0], [1, "x"]]}]}, r"walls\[0\]\.points\[1\]\[1\]"),
    ({"walls": [{"points": [[0, 0], [1, 1]], "glossy": "yes"}]}, r"walls\[0\]\.glossy"),
    ({"walls": [{"points": [[0, 0], [1, 1]], "colour": 3}]}, "unknown field"),
    ({"walls": [{"points": [[0, 0], [0, 0]]}]}, "equal"),
    ({"boxes": [{"center": [1, 1]}]}, "size"),
    ({"boxes": [{"polygon": [[0, 0], [1, 1], [2, 2]]}]}, "no area"),
    ({"start_pose": {"x_cm": 1}}, "y_cm"),
    ({"path": {"waypoints": [[1, 2, -3]]}}, r"path\.waypoints\[0\]\[2\]"),
    ({"scans": 0}, "scans"),
    ({"sensor": {"glossy_p_lost": 1.5}}, "sensor.glossy_p_lost"),
    ({"sensor": {"glossy_p_lost": 0.8, "glossy_p_mirror": 0.5}}, "exceed 1"),
    ({"robot": {"ticks_per_rev": 1.5}}, "robot.ticks_per_rev"),
    ({"plate": {"distance_cm": float("nan")}}, "plate.distance_cm"),
    ({"wat": 1}, "unknown field"),
    ({"walls": [{"points": [[0, 0], [1, 1]], "material": "wood"}]}, r"walls\[0\]\.material"),
    ({"boxes": [{"center": [1, 1], "size": [2, 2], "glossy": True, "material": "glass"}]}, "contradicts"),
    ({"sensor": {"glass_p_pass": -0.1}}, "sensor.glass_p_pass"),
])
def test_bad_world_fields_are_named(tmp_path, change, field):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_world(**change)))
    with pytest.raises(FormatError, match=field) as err:
        World.load(path)
    assert str(path) in str(err.value)


def test_bad_json_names_line(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"format": "irmap-world",\n "version": 1,\n "walls": [}\n')
    with pytest.raises(FormatError, match=r"broken\.json: line 3"):
        World.load(path)


def test_unknown_world_name_lists_bundled():
    with pytest.raises(FileNotFoundError, match="lecture_room"):
        World.load("no_such_world")


def test_rotated_box_and_thick_wall_geometry():
    w = World.from_dict(_world(
        walls=[{"points": [[0, 0], [100, 0], [100, -100]], "thickness_cm": 10}],
        boxes=[{"center": [50, -50], "size": [20, 10], "angle_deg": 90}]))
    # the box rotated by 90 degrees is 10 wide in x and 20 tall in y
    box = w.solids[-1]
    assert np.allclose(box[:, 0].min(), 45) and np.allclose(box[:, 0].max(), 55)
    assert np.allclose(box[:, 1].min(), -60) and np.allclose(box[:, 1].max(), -40)
    # the thick wall's first rectangle starts at the free end (x=0) and runs past the corner
    first = w.solids[0]
    assert np.isclose(first[:, 0].min(), 0.0) and np.isclose(first[:, 0].max(), 105.0)
    assert np.isclose(first[:, 1].min(), -5.0) and np.isclose(first[:, 1].max(), 5.0)


# -- ray casting ----------------------------------------------------------------
def _brute_force_cast(o, d, segs):
    """First hit by solving each ray/segment pair on its own (a 2x2 system)."""
    best = math.inf
    for x1, y1, x2, y2 in segs:
        a = np.array([[d[0], -(x2 - x1)], [d[1], -(y2 - y1)]])
        if abs(np.linalg.det(a)) < 1e-12:
            continue
        t, u = np.linalg.solve(a, [x1 - o[0], y1 - o[1]])
        if t > 1e-6 and 0 <= u <= 1:
            best = min(best, t)
    return best


@settings(max_examples=30, deadline=None)
@given(st.floats(10, 1100), st.floats(-900, -150), st.floats(-math.pi, math.pi))
def test_cast_rays_matches_brute_force(x, y, heading):
    room = World.load("lecture_room")
    dirs = beam_directions(heading)
    hits = cast_rays((x, y), dirs, room.segments, room.glossy)
    for k in range(0, len(dirs), 9):
        expect = _brute_force_cast((x, y), dirs[k], room.segments)
        if math.isinf(expect):
            assert math.isinf(hits.distance_cm[k])
        else:
            assert hits.distance_cm[k] == pytest.approx(expect, rel=1e-9, abs=1e-7)


def test_cast_rays_incidence_and_normal():
    seg = np.array([[100.0, -50.0, 100.0, 50.0]])  # a wall at x = 100
    ang = np.deg2rad([0.0, 20.0, 60.0])
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    h = cast_rays((0.0, 0.0), d, seg, np.array([True]))
    assert np.allclose(h.distance_cm[:2], [100.0, 100.0 / math.cos(math.radians(20))])
    assert math.isinf(h.distance_cm[2])  # passes above the wall's end (y = 173 > 50)
    assert np.allclose(h.cos_incidence[:2], np.cos(ang[:2]))
    assert np.allclose(h.normal[0], [-1.0, 0.0])  # faces the ray's origin
    assert h.glossy[:2].all() and not h.glossy[2] and h.segment[2] == -1


def test_sensor_pose_applies_the_mount():
    sx, sy, sh = sensor_pose(Pose(10.0, 20.0, math.pi / 2))
    assert (sx, sy) == pytest.approx((10.0, 20.0 + PB9_01.mount.x_cm))
    assert sh == pytest.approx(math.pi / 2)


# -- ground truth -----------------------------------------------------------------
def test_rasterise_hand_checked():
    # one horizontal wall from x=0 to x=20 at y=-10, and a 10x10 box centred on (50, -30)
    w = World.from_dict(_world(walls=[{"points": [[0, -10], [20, -10]]}],
                               boxes=[{"center": [50, -30], "size": [10, 10]}]))
    occ = w.rasterise(rows=10, cols=15, cell_cm=5.0, x0_cm=0.0, y0_cm=0.0)
    expect = np.zeros((10, 15), bool)
    expect[2, 0:5] = True  # y=-10 is row 2; x = 0..20 are columns 0..4
    # the box spans x 45..55, y -35..-25: its edges lie on cell boundaries 45/55 -> cells whose
    # square the edge crosses: columns 9..11 (x 45..55 with centres 45, 50, 55) and rows 5..7
    expect[5:8, 9:12] = True
    assert np.array_equal(occ, expect)


def test_rasterise_faces_on_cell_boundaries_are_symmetric():
    # cell centres at multiples of 5: x = 7.5 and y = -7.5 are cell boundaries
    # a 15 cm solid between boundaries (x 2.5..17.5, y -2.5..-17.5) covers exactly 3 x 3 cells,
    # whichever side a face is on (a half-open rule would add a column east and a row south)
    w = World.from_dict(_world(walls=[], boxes=[{"center": [10, -10], "size": [15, 15]}]))
    occ = w.rasterise(rows=6, cols=6, cell_cm=5.0, x0_cm=0.0, y0_cm=0.0)
    expect = np.zeros((6, 6), bool)
    expect[1:4, 1:4] = True
    assert np.array_equal(occ, expect)
    # a zero-thickness wall on the boundary x = 12.5 belongs to the squares on both sides
    w = World.from_dict(_world(walls=[{"points": [[12.5, 0], [12.5, -20]]}]))
    occ = w.rasterise(rows=6, cols=6, cell_cm=5.0, x0_cm=0.0, y0_cm=0.0)
    assert occ[0:5, 2].all() and occ[0:5, 3].all() and occ.sum() == 10
    # ... and on a cell centre to that column alone
    w = World.from_dict(_world(walls=[{"points": [[10, 0], [10, -20]]}]))
    occ = w.rasterise(rows=6, cols=6, cell_cm=5.0, x0_cm=0.0, y0_cm=0.0)
    assert occ[0:5, 2].all() and occ.sum() == 5


def test_observed_truth_in_a_square_room():
    w = World.from_dict(_world())  # 400 x 400 room
    pose = Pose(200.0, -200.0, 0.0)  # sensor at (212, -200), facing +x
    obs, vis = observed_truth(w, [pose], 81, 81, 5.0, 0.0, 0.0)
    occ = w.rasterise(81, 81, 5.0, 0.0, 0.0)
    assert obs.any() and not (obs & ~occ).any()  # only true surface cells
    # the wall behind the robot (x = 0) is never seen: 212 cm behind the sensor
    assert not obs[:, 0].any()
    # the wall ahead at x = 400 (column 80) is, at 188 cm
    assert obs[40, 80]
    assert vis[40, 50] and vis[40, 79] and not vis[40, 30]  # cells crossed by the centre beam only ahead
    # range limits: a robot 320 cm from every wall it faces sees nothing of it
    w2 = World.from_dict(_world(walls=[{"points": [[600, -100], [600, 100]]}]))
    obs2, _ = observed_truth(w2, [Pose(268.0, 0.0, 0.0)], 81, 161, 5.0, 0.0, 200.0)
    assert not obs2.any()  # sensor at 280: the wall is 320 cm away
    obs3, _ = observed_truth(w2, [Pose(290.0, 0.0, 0.0)], 81, 161, 5.0, 0.0, 200.0)
    assert obs3.any()  # 298 cm: within range


def test_ground_truth_round_trip_and_bad_files(tmp_path):
    room = World.load("lecture_room")
    gt = ground_truth(room, [room.start_pose], 60, 80, 5.0, 100.0, -100.0)
    assert set(gt.regions) == set(room.regions)
    assert not (gt.free & gt.occupied).any()
    assert not (gt.free & ~gt.regions["interior"]).any()
    path = tmp_path / "t.npz"
    gt.save(path)
    back = GroundTruth.load(path)
    for name in ("occupied", "observable", "visible", "free"):
        assert np.array_equal(getattr(back, name), getattr(gt, name))
    assert (back.cell_cm, back.x0_cm, back.y0_cm, back.world) == (5.0, 100.0, -100.0, "lecture_room")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(FormatError, match="bad.npz"):
        GroundTruth.load(bad)
    other = tmp_path / "other.npz"
    np.savez(other, occupied=np.zeros((2, 2), bool))
    with pytest.raises(FormatError, match="meta"):
        GroundTruth.load(other)


def test_missing_world_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such world file"):
        World.load(tmp_path / "gone.json")


def test_the_example_in_docs_worlds_md_loads():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "worlds.md").read_text()
    block = text.split("```json", 1)[1].split("```", 1)[0]
    w = World.from_dict(json.loads(block), source="docs/worlds.md")
    assert w.name == "my_lab" and w.scans == 635 and w.plate is not None
    assert len(w.path) == 3 and w.path[1].speed_cm_s == 10.0 and w.path[0].speed_cm_s == 18.367
    assert w.glossy.sum() == 5  # the glossy wall segment and the 4 edges of box B
    assert w.glass.sum() == 1  # the glass door


# -- glass -------------------------------------------------------------------
def test_glass_material_is_parsed_and_kept_apart_from_glossy():
    w = World.from_dict(_world(walls=[
        {"points": [[0, 0], [400, 0], [400, -400], [0, -400]], "closed": True},
        {"points": [[200, 0], [200, -100]], "material": "glass"},
        {"points": [[300, 0], [300, -100]], "material": "glossy"},
        {"points": [[100, 0], [100, -100]], "glossy": True, "material": "glossy"},
    ], boxes=[{"center": [200, -300], "size": [20, 20], "material": "glass"}]))
    assert w.glass.sum() == 1 + 4 and w.glossy.sum() == 2
    assert not (w.glass & w.glossy).any() and w.has_glass
    assert not World.from_dict(_world()).has_glass
    assert len(World.from_dict(_world()).glass) == 4


def test_observed_truth_sees_glass_and_what_lies_behind_it():
    # a glass pane at x = 100 in front of a matte wall at x = 200, seen head-on
    w = World.from_dict({"format": "irmap-world", "version": 1, "name": "g",
                         "walls": [{"points": [[100, 100], [100, -100]], "material": "glass"},
                                   {"points": [[200, 100], [200, -100]]}]})
    pose = Pose(-PB9_01.mount.x_cm, 0.0, 0.0)
    obs, vis = observed_truth(w, [pose], 60, 60, 5.0, -50.0, 150.0)
    col = lambda x: int(round((x + 50.0) / 5.0))  # noqa: E731
    row = int(round(150.0 / 5.0))
    assert obs[row, col(100)] and obs[row, col(200)]
    assert vis[row, col(150)]  # the space between the pane and the wall is explored


# -- the bundled worlds of our own design ------------------------------------
OWN_WORLDS = ("office_thin", "corridor_doors", "cluttered_lab", "loop_ring")


def _waypoint_line(world):
    pts = [(world.start_pose.x_cm, world.start_pose.y_cm)] + [(w.x_cm, w.y_cm) for w in world.path]
    return np.array(pts)


@pytest.mark.parametrize("name", OWN_WORLDS)
def test_own_worlds_are_mappable_on_the_default_grid(name):
    w = World.load(name)
    assert w.name == name and w.description and w.scans and len(w.path) >= 2
    xmin, xmax, ymin, ymax = w.bounds_cm()
    assert 0 <= xmin and xmax <= 1750 and -1750 <= ymin and ymax <= 0
    assert "interior" in w.regions and len(w.regions) >= 4
    line = _waypoint_line(w)
    # the path stays in the free interior, clear of every surface by more than the robot's half width
    ring = np.stack([np.cos(np.linspace(0, 2 * np.pi, 90, endpoint=False)),
                     np.sin(np.linspace(0, 2 * np.pi, 90, endpoint=False))], axis=1)
    for a, b in zip(line[:-1], line[1:]):
        for t in np.linspace(0.0, 1.0, max(2, int(np.hypot(*(b - a)) / 10.0))):
            p = a + t * (b - a)
            assert points_in_polygon(np.array([p[0]]), np.array([p[1]]), w.regions["interior"])[0]
            assert not any(points_in_polygon(np.array([p[0]]), np.array([p[1]]), s)[0] for s in w.solids)
            assert cast_rays(p, ring, w.segments).distance_cm.min() > 25.0, (name, p)
            # and some structure within the sensor's reach everywhere along the way
            assert cast_rays(p, ring, w.segments).distance_cm.min() < 150.0, (name, p)


def test_office_has_thin_walls_and_a_glass_door_the_corridor_glossy_doors():
    office = World.load("office_thin")
    assert not office.solids or all(len(s) >= 3 for s in office.solids)
    assert office.has_glass and office.glass.sum() == 1
    # every wall is a single segment: apart from the boxes' edges, no wall has a solid
    box_edges = sum(len(s) for s in office.solids)
    assert len(office.segments) - box_edges == 4 + 11 and len(office.solids) == 6
    corridor = World.load("corridor_doors")
    assert corridor.glossy.sum() >= 3 and not corridor.has_glass
    lab = World.load("cluttered_lab")
    small = [s for s in lab.solids if np.ptp(s[:, 0]) <= 5.5 and np.ptp(s[:, 1]) <= 5.5]
    assert len(small) >= 12 + 3 * 4 + 5 * 4  # rack posts, table legs, chair legs


def test_loop_world_is_a_ring_of_30_m_that_comes_back_to_its_start():
    w = World.load("loop_ring")
    line = _waypoint_line(w)
    length = np.hypot(*np.diff(line, axis=0).T).sum()
    assert length >= 3000.0 + 300.0  # once round, and on past the start
    start = line[0]
    # the path passes the start again after going round
    d = np.hypot(*(line - start).T)
    assert d[len(line) // 2] > 500.0
    seg_a, seg_b = line[-2], line[-1]
    u = np.dot(start - seg_a, seg_b - seg_a) / np.dot(seg_b - seg_a, seg_b - seg_a)
    e, r = seg_b - seg_a, start - seg_a
    assert 0.0 < u < 1.0 and abs(e[0] * r[1] - e[1] * r[0]) / np.hypot(*e) < 5.0  # on the last leg
