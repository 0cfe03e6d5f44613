"""The matcher has no bias of its own: noise-free scans matched from the true pose come back there.

Scans of the lecture room taken standing still at scattered poses (every
heading, no sensor noise, no sweep), a hit map made of them at their true
poses, and each scan matched against it from its true pose: any asymmetry in
the code (a heading grid off centre, a tie broken to one side, a half-cell
offset between where the hit map counts a point and where the field is read,
a rotation about the wrong point) shows as a mean error over the poses; the
geometry of one room averages out over headings spread all round.
"""

import math

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper
from irmap_gui.core.pose import se2
from irmap_gui.core.pose.matcher import HitMap, match_points
from irmap_gui.core.spec import PB9_01
from irmap_gui.device.world import World
from irmap_gui.resources import world_path

from . import _sim

N_POSES = 160


@pytest.fixture(scope="module")
def noise_free_room():
    world = World.load(world_path("lecture_room"))
    for key, value in (("noise", False), ("sweep_s", 0.0), ("p_dropout", 0.0), ("glossy_p_lost", 0.0),
                       ("glossy_p_mirror", 0.0)):
        world.sensor[key] = value
    rng = np.random.default_rng(11)
    # inside the lecture room, clear of its walls and of box A (820..920, -630..-530)
    poses = []
    while len(poses) < N_POSES:
        x, y = rng.uniform(660, 1120), rng.uniform(-860, -310)
        if 780 < x < 960 and -670 < y < -490:
            continue
        poses.append((x, y, rng.uniform(-math.pi, math.pi)))
    poses = np.array(poses)
    mapper = Mapper(spec=PB9_01)
    pts = [_sim.points(mapper, r) for r in _sim.scans_at(world, poses)]
    return poses, pts


def _errors(poses, pts):
    """Per scan: the match's error in the robot's frame (forward, left, heading) and in the world's (x, y)."""
    hits = HitMap()
    for p, q in zip(poses, pts):
        hits.add(p, q)
    out = []
    for p, q in zip(poses, pts):
        if len(q) >= 10:
            m = match_points(hits.grid, q, p).matched_pose
            out.append((*se2.between(p, m), m[0] - p[0], m[1] - p[1]))
    return np.array(out)


def test_noise_free_matches_are_unbiased(noise_free_room):
    err = _errors(*noise_free_room)
    assert len(err) > 0.8 * N_POSES
    forward, left, heading = err[:, 0].mean(), err[:, 1].mean(), math.degrees(err[:, 2].mean())
    assert abs(heading) < 0.05, f"mean heading error {heading:+.3f} deg"
    assert abs(forward) < 0.5 and abs(left) < 0.5, f"mean error {forward:+.2f} cm forward, {left:+.2f} cm left"
    # an offset fixed in the grid (half a cell between the hit map and the field) averages out over
    # headings in the robot's frame, not in the world's
    wx, wy = err[:, 3].mean(), err[:, 4].mean()
    assert abs(wx) < 0.5 and abs(wy) < 0.5, f"mean error {wx:+.2f} cm in x, {wy:+.2f} cm in y"
    # the matches themselves sit on the truth (the mean carries the few scans that see little)
    assert abs(np.median(np.degrees(err[:, 2]))) < 0.02
    assert np.median(np.hypot(err[:, 0], err[:, 1])) < 0.5
