"""Scan-to-map matching: known offsets recovered, a wrong prior refused, a corridor flagged."""

import math

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper
from irmap_gui.core.pose import matcher
from irmap_gui.core.pose.matcher import HitMap, MatcherSettings, match_points
from irmap_gui.core.spec import PB9_01
from irmap_gui.device.world import World

from . import _sim

N_SCANS = 160


@pytest.fixture(scope="module")
def room():
    poses, ranges, world = _sim.run("lecture_room", N_SCANS)
    mapper = _sim.build_map(poses, ranges)
    hits = HitMap()
    for p, r in zip(poses, ranges):
        hits.add(p, _sim.points(mapper, r))
    return poses, ranges, mapper, hits


# scans of the run with enough structure in view (most of the 91 beams return)
PICKS = (20, 50, 80, 130)
OFFSETS = ((12.0, -9.0, 8.0), (-15.0, 10.0, -12.0), (18.0, 16.0, 3.0), (-6.0, -17.0, 14.0))


@pytest.mark.parametrize("k, off", list(zip(PICKS, OFFSETS)))
def test_recovers_a_known_offset_against_the_mapper_grid(room, k, off):
    poses, ranges, mapper, _ = room
    prior = poses[k] + np.array([off[0], off[1], math.radians(off[2])])
    r = match_points(mapper.grid, _sim.points(mapper, ranges[k]), prior)
    err = r.matched_pose - poses[k]
    assert r.verdict in ("ok", "ill_constrained"), r.reason
    # the grid's occupied layer lies half a cell behind the surfaces: one cell of slack
    assert math.hypot(err[0], err[1]) < 5.0
    assert abs(math.degrees(err[2])) < 1.0
    assert r.score > 0.5
    assert np.all(np.linalg.eigvalsh(r.covariance) > 0)


@pytest.mark.parametrize("k, off", list(zip(PICKS, OFFSETS)))
def test_recovers_a_known_offset_against_the_hit_map(room, k, off):
    poses, ranges, mapper, hits = room
    prior = poses[k] + np.array([off[0], off[1], math.radians(off[2])])
    r = match_points(hits.grid, _sim.points(mapper, ranges[k]), prior)
    err = r.matched_pose - poses[k]
    assert r.accepted, r.reason
    assert math.hypot(err[0], err[1]) < 6.0
    assert abs(math.degrees(err[2])) < 1.0


@pytest.mark.parametrize("off", [(70.0, 0.0, 0.0), (0.0, -60.0, 0.0), (0.0, 0.0, 40.0), (45.0, 45.0, 25.0)])
def test_a_prior_outside_the_window_is_a_poor_match(room, off):
    poses, ranges, mapper, hits = room
    k = 50
    prior = poses[k] + np.array([off[0], off[1], math.radians(off[2])])
    for grid in (mapper.grid, hits.grid):
        r = match_points(grid, _sim.points(mapper, ranges[k]), prior)
        assert r.verdict == "poor", (off, r.verdict, r.reason, r.score)
        assert not r.accepted
        assert np.array_equal(r.pose, prior)
        assert r.reason


def test_no_map_and_too_few_points_fall_back(room):
    poses, ranges, mapper, _ = room
    pts = _sim.points(mapper, ranges[50])
    empty = Mapper(spec=PB9_01).grid
    r = match_points(empty, pts, poses[50])
    assert r.verdict == "no_map" and np.array_equal(r.pose, poses[50])
    r = match_points(mapper.grid, pts[:3], poses[50])
    assert r.verdict == "too_few_points"


CORRIDOR = {"format": "irmap-world", "version": 1, "name": "corridor",
            "walls": [{"points": [[0, 0], [1500, 0]]}, {"points": [[0, -120], [1500, -120]]}],
            "start_pose": {"x_cm": 100.0, "y_cm": -60.0, "theta_deg": 0.0}}


def test_a_corridor_only_view_is_ill_constrained_along_the_corridor():
    world = World.from_dict(CORRIDOR)
    poses = np.array([[x, -60.0, 0.0] for x in np.arange(500.0, 900.0, 10.0)])
    ranges = _sim.scans_at(world, poses)
    mapper = _sim.build_map(poses, ranges)
    hits = HitMap()
    for p, r in zip(poses, ranges):
        hits.add(p, _sim.points(mapper, r))
    k = 20
    true = poses[k]
    prior = true + np.array([12.0, 6.0, math.radians(4.0)])
    for grid in (mapper.grid, hits.grid):
        r = match_points(grid, _sim.points(mapper, ranges[k]), prior)
        assert r.verdict == "ill_constrained", (r.verdict, r.reason)
        assert "along" in r.reason
        # the flat direction is the corridor's (0 deg, i.e. x), within 10 deg
        d = r.flat_direction_deg
        assert min(d, 180.0 - d) < 10.0
        # across the corridor and in heading the match is taken; along it the prior stays
        assert abs(r.pose[1] - true[1]) < 3.0
        assert abs(math.degrees(r.pose[2] - true[2])) < 1.0
        assert r.pose[0] == pytest.approx(prior[0], abs=1.0)
        assert r.accepted


def test_settings_are_checked():
    with pytest.raises(ValueError, match="window_xy_cm"):
        MatcherSettings(window_xy_cm=0.0).validate()
    with pytest.raises(ValueError, match="coarse_cells"):
        MatcherSettings(coarse_cells=0).validate()


def test_the_search_covers_the_pb9_turn_and_window_by_default():
    s = MatcherSettings()
    off = matcher.theta_offsets(s, 5.0, 312.0)
    assert math.degrees(off[-1]) >= 15.0 and math.degrees(off[0]) <= -15.0
    assert math.degrees(off[1] - off[0]) < 1.0
    assert s.window_xy_cm >= 20.0


def test_branch_and_bound_finds_the_full_search_optimum(room):
    """With one block covering the whole window (no pruning possible) the answer is the same."""
    poses, ranges, mapper, hits = room
    pts = _sim.points(mapper, ranges[80])
    prior = poses[80] + np.array([7.0, -4.0, math.radians(5.0)])
    a = match_points(hits.grid, pts, prior, MatcherSettings(refine_iterations=0))
    b = match_points(hits.grid, pts, prior, MatcherSettings(refine_iterations=0, coarse_cells=9))
    assert np.allclose(a.matched_pose, b.matched_pose)
    assert a.stats["poses_scored"] < b.stats["poses_scored"] * 2


def _corridor_seen_more_behind():
    """Two walls 120 cm apart; behind the robot (x < 0) seen by many scans, the
    hits spread over a band three cells wide; ahead seen once, a line one cell thick."""
    hm = HitMap(5.0, 0.0, 0.0)
    pts = []
    for y in (60.0, -60.0):
        xb = np.arange(-200.0, 0.0, 5.0)
        pts += [np.c_[xb, np.full(len(xb), y)]] * 8
        pts += [np.c_[xb, np.full(len(xb), y + 5.0)], np.c_[xb, np.full(len(xb), y - 5.0)]] * 4
        xa = np.arange(0.0, 200.0, 5.0)
        pts.append(np.c_[xa, np.full(len(xa), y)])
    hm.add((0.0, 0.0, 0.0), np.vstack(pts))
    xs = np.arange(-150.0, 150.0, 4.0)
    scan = np.vstack([np.c_[xs, np.full(len(xs), 60.0)], np.c_[xs, np.full(len(xs), -60.0)]])
    return hm, scan


def test_a_corridor_seen_more_behind_pulls_the_match_back_unless_the_field_is_capped():
    """The summed field reads higher where a surface's hits spread over more
    cells (seen more often), so a scan along a corridor is drawn towards the
    better-mapped part behind it, and the score's slope makes that look
    constrained. Capped at 1 every ridge reads alike: the corridor is flat
    along its length, the gate says so, and the prior stays."""
    hm, scan = _corridor_seen_more_behind()
    prior = np.zeros(3)
    pulled = match_points(hm.grid, scan, prior, MatcherSettings())
    assert pulled.matched_pose[0] < -5.0 and pulled.verdict == "ok"
    capped = match_points(hm.grid, scan, prior, MatcherSettings(field_cap=1.0))
    assert capped.verdict == "ill_constrained" and "along" in capped.reason
    d = capped.flat_direction_deg
    assert min(d, 180.0 - d) < 10.0
    assert abs(capped.pose[0]) < 0.5 and abs(capped.pose[1]) < 1.0
    with pytest.raises(ValueError, match="field_cap"):
        MatcherSettings(field_cap=0.0).validate()


def test_the_coarse_block_size_changes_the_work_not_the_answer(room):
    """Up to 4-cell blocks the field's box is the same, so the answer is too, bit for bit."""
    poses, ranges, mapper, hits = room
    for k, off in ((80, (7.0, -4.0, 5.0)), (120, (-9.0, 3.0, -8.0)), (40, (0.0, 0.0, 0.0))):
        pts = _sim.points(mapper, ranges[k])
        prior = poses[k] + np.array([off[0], off[1], math.radians(off[2])])
        res = {c: match_points(hits.grid, pts, prior, MatcherSettings(coarse_cells=c)) for c in (2, 3, 4)}
        for c in (2, 4):
            assert np.array_equal(res[c].matched_pose, res[3].matched_pose)
            assert np.array_equal(res[c].covariance, res[3].covariance)
            assert res[c].score == res[3].score and res[c].verdict == res[3].verdict
        assert res[3].stats["poses_scored"] < res[4].stats["poses_scored"]
