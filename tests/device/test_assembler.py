"""Scans paired with poses interpolated from odometry."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from irmap_gui.core.spec import PB9_01
from irmap_gui.device.assembler import ScanAssembler, interpolate_pose, wrap_angle
from irmap_gui.device.protocol import IdentityFrame, OdometryFrame, ScanFrame

N = 91


def scan(seq, t_ms, value=1000):
    return ScanFrame(seq, t_ms, (value,) * N)


def odo(t_ms, x_mm=0, y_mm=0, th_mdeg=0):
    return OdometryFrame(t_ms, x_mm, y_mm, th_mdeg, 0, 0)


def test_pose_is_interpolated_at_the_scan_time():
    a = ScanAssembler(PB9_01)
    assert a.push(odo(0, 0, 0, 0)) == []
    assert a.push(scan(1, 100), host_t_s=12.5) == []  # waits for the odometry after it
    (s,) = a.push(odo(200, 100, 200, 90000))
    assert s.seq == 1 and s.t_s == 0.1 and s.host_t_s == 12.5
    assert (s.pose.x_cm, s.pose.y_cm) == pytest.approx((5.0, 10.0))
    assert s.pose.theta_rad == pytest.approx(math.radians(45))
    assert s.ranges_cm[0] == pytest.approx(100.0)


def test_odometry_at_the_scan_time_gives_the_scan_at_once():
    a = ScanAssembler(PB9_01)
    a.push(odo(160, 3300, -3300, 0))
    (s,) = a.push(scan(0, 160))
    assert (s.pose.x_cm, s.pose.y_cm, s.pose.theta_rad) == (330.0, -330.0, 0.0)


@pytest.mark.parametrize("th1_mdeg", [-170000, 190000, 190000 + 360000])
def test_heading_takes_the_shortest_arc(th1_mdeg):
    a = ScanAssembler(PB9_01)
    a.push(odo(0, th_mdeg=170000))
    a.push(scan(1, 25))
    (s,) = a.push(odo(100, th_mdeg=th1_mdeg))
    # 170 deg -> 190 deg (= -170): a quarter of the 20 deg arc is 175 deg, not 85 deg
    assert math.degrees(s.pose.theta_rad) == pytest.approx(175.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 400), st.integers(-5000, 5000), st.integers(-5000, 5000),
                          st.integers(-170000, 170000)), min_size=2, max_size=12),
       st.lists(st.floats(0.0, 1.0), min_size=1, max_size=10))
def test_interpolation_matches_an_independent_reference(steps, fracs):
    """x, y by numpy.interp; theta by interpolating the unwrapped heading."""
    t = np.cumsum([s[0] for s in steps])
    x = np.cumsum([s[1] for s in steps])
    y = np.cumsum([s[2] for s in steps])
    # headings with steps under 170 deg, so the unwrapped series is the shortest-arc path
    th = np.cumsum([s[3] for s in steps])
    scan_t = sorted({int(round(t[0] + f * (t[-1] - t[0]))) for f in fracs})
    # many scans between two odometry frames: let them all wait (the default bound is 8)
    # (the sense checks off: the steps here are arbitrary, not a robot's)
    a = ScanAssembler(PB9_01, max_pending=64, max_wait_ms=10**6, max_speed_cm_s=math.inf,
                      max_turn_deg_s=math.inf)
    out = []
    frames = [(int(ti), odo(int(ti), int(xi), int(yi), int(hi))) for ti, xi, yi, hi in zip(t, x, y, th)]
    frames += [(st_ + 0.5, scan(k, st_)) for k, st_ in enumerate(scan_t)]  # scans after same-time odo
    for _, f in sorted(frames, key=lambda p: p[0]):
        out += a.push(f)
    out += a.flush_scans()
    assert [s.seq for s in out] == list(range(len(scan_t)))
    for s, ts in zip(out, scan_t):
        assert s.pose.x_cm == pytest.approx(np.interp(ts, t, x) / 10.0, abs=1e-9)
        assert s.pose.y_cm == pytest.approx(np.interp(ts, t, y) / 10.0, abs=1e-9)
        ref = math.radians(np.interp(ts, t, th) / 1000.0)
        assert abs(wrap_angle(s.pose.theta_rad - ref)) < 1e-9
        assert -math.pi < s.pose.theta_rad <= math.pi


def test_interpolate_pose_is_exact_at_the_ends():
    p0, p1 = (1.0, 2.0, 3.0), (4.0, 5.0, -3.0)
    a = interpolate_pose(10, p0, 20, p1, 10)
    b = interpolate_pose(10, p0, 20, p1, 20)
    assert (a.x_cm, a.y_cm) == (1.0, 2.0) and a.theta_rad == pytest.approx(3.0)
    assert (b.x_cm, b.y_cm) == (4.0, 5.0) and b.theta_rad == pytest.approx(-3.0)


def test_waiting_is_bounded_then_the_nearest_pose_is_held_or_none():
    a = ScanAssembler(PB9_01, max_wait_ms=500, hold_ms=250)
    a.push(odo(0, 1000, 0, 0))
    out = []
    for k, t in enumerate([160, 320, 480, 640, 800]):
        out += a.push(scan(k, t))
    # the scan at 160 waited until a frame newer than 660 ms (the one at 800)
    assert [s.seq for s in out] == [0]
    assert out[0].pose.x_cm == 100.0           # held: 160 ms from the last odometry
    rest = a.flush_scans()                     # 320 ms and more away: no pose
    assert [s.seq for s in rest] == [1, 2, 3, 4] and all(s.pose is None for s in rest)
    assert a.stats.held_poses == 1 and a.stats.without_pose == 4 and a.stats.scans == 5


def test_pending_scans_are_bounded_in_number():
    a = ScanAssembler(PB9_01, max_wait_ms=10**9, max_pending=3)
    a.push(odo(0))
    out = []
    for k in range(10):
        out += a.push(scan(k, 100 + k))
        assert len(a.get_state()["pending"]) <= 3
    assert [s.seq for s in out] == list(range(7))


def test_without_any_odometry_scans_pass_at_once_without_pose():
    a = ScanAssembler(PB9_01)
    (s,) = a.push(scan(0, 100))
    assert s.pose is None and a.stats.without_pose == 1


def test_sequence_gaps_and_out_of_order_scans_are_counted():
    a = ScanAssembler(PB9_01)
    a.push(odo(0))
    seqs = []
    for k in (1, 2, 5, 5, 4, 6):
        a.push(odo(k * 160))
        seqs += [s.seq for s in a.push(scan(k, k * 160 + 0))]
    assert seqs == [1, 2, 5, 6]
    assert a.stats.dropped == 2 and a.stats.out_of_order == 2


def test_sequence_wraps_at_2_to_the_32():
    a = ScanAssembler(PB9_01)
    a.push(odo(10))
    got = [s.seq for k in (2**32 - 2, 2**32 - 1, 0, 1) for s in a.push(scan(k, 10))]
    assert got == [2**32 - 2, 2**32 - 1, 0, 1] and a.stats.dropped == 0


def test_device_restart_clears_odometry():
    a = ScanAssembler(PB9_01)
    a.push(odo(50000, 5000, 0, 0))
    a.push(scan(300, 50000))
    assert a.push(odo(160, 0, 0, 0)) == []  # time went far back: the next frame decides
    (s,) = a.push(scan(0, 160))            # it agrees: a restart
    assert s.pose.x_cm == 0.0 and a.stats.restarts == 1 and a.stats.out_of_order == 0


def test_beam_count_is_checked_against_the_identity_and_the_sensor():
    a = ScanAssembler(PB9_01)
    a.push(IdentityFrame("PB9-01", "1.0", 1, 91, -80100, 1780, 160))
    assert a.push(ScanFrame(0, 0, (1,) * 90)) == []
    assert a.stats.unusable["beam_mismatch"] == 1
    a.push(IdentityFrame("XX", "1.0", 2, 181, -90000, 1000, 100))
    assert any("181 beams" in p for p in a.problems)
    assert any("protocol version 2" in p for p in a.problems)
    assert a.push(ScanFrame(1, 0, (1,) * 181)) == []  # the mapper's sensor has 91
    assert a.stats.unusable["beam_mismatch"] == 2


def test_no_return_becomes_nan():
    a = ScanAssembler(PB9_01)
    (s,) = a.push(ScanFrame(0, 0, (0,) + (1500,) * 90))
    assert np.isnan(s.ranges_cm[0]) and s.ranges_cm[1] == 150.0


def test_a_beam_layout_that_disagrees_with_the_spec_is_noted():
    a = ScanAssembler(PB9_01)
    a.push(IdentityFrame("PB9-01", "1.0", 1, 91, -80100, 1780, 160))
    assert a.problems == []
    a.push(IdentityFrame("PB9-01", "1.0", 1, 91, -90000, 2000, 160))
    (p,) = a.problems
    assert "-90.00 deg" in p and "2.000 deg steps" in p


frame_st = st.one_of(
    st.builds(lambda s, t, n: ScanFrame(s, t, (500,) * n), st.integers(0, 40),
              st.integers(0, 5000), st.sampled_from([91, 91, 91, 90])),
    st.builds(lambda t, x, h: OdometryFrame(t, x, 0, h, 0, 0), st.integers(0, 5000),
              st.integers(-10**6, 10**6), st.integers(-10**7, 10**7)),
    st.just(IdentityFrame("PB9-01", "1.0", 1, 91, -80100, 1780, 160)),
)


@settings(max_examples=150, deadline=None)
@given(st.lists(frame_st, max_size=60))
def test_every_scan_frame_is_emitted_once_or_counted(frames):
    a = ScanAssembler(PB9_01)
    out = []
    for f in frames:
        out += a.push(f)
    out += a.flush_scans()
    n_scan_frames = sum(isinstance(f, ScanFrame) for f in frames)
    s = a.stats
    assert len(out) == s.scans
    assert (s.scans + s.out_of_order + s.unusable["beam_mismatch"] + s.unusable["pose_jump"]
            == n_scan_frames)
    for scan in out:
        assert scan.pose is None or (scan.pose.is_finite() and -math.pi < scan.pose.theta_rad <= math.pi)
    assert len(a.get_state()["pending"]) == 0


# -- sense checks: impossible odometry steps and wild time stamps ------------------

def run(a, frames):
    out = []
    for f in frames:
        out += a.push(f)
    return out + a.flush_scans()


def robot_stream(n, jump=None, wild_t_at=None):
    """A robot at 50 cm/s along x: ODO every 20 ms, a SCAN every 160 ms at an ODO time.

    ``jump(k)``: an offset in mm added to the k-th odometry frame's x.
    ``wild_t_at``: the scan seq whose time stamp is replaced by 2**32 - 1.
    """
    frames = []
    for k in range(n * 8 + 1):
        t = 20 * k
        x = 10 * k + (jump(k) if jump else 0)
        frames.append(odo(t, x, 0, 0))
        if k % 8 == 0 and k:
            seq = k // 8 - 1
            frames.append(scan(seq, 2**32 - 1 if seq == wild_t_at else t))
    return frames


def test_odometry_jumping_99_m_every_frame_maps_nothing_and_is_counted():
    a = ScanAssembler(PB9_01)
    out = run(a, robot_stream(40, jump=lambda k: 99_000 * (1 if k % 2 else -1)))
    assert out == [] and a.stats.unusable["pose_jump"] == 40 and a.stats.scans == 0


def test_plausible_odometry_passes_and_one_glitch_costs_one_scan():
    a = ScanAssembler(PB9_01)
    assert len(run(a, robot_stream(40))) == 40 and a.stats.unusable["pose_jump"] == 0
    a = ScanAssembler(PB9_01)
    out = run(a, robot_stream(40, jump=lambda k: 99_000 if k == 80 else 0))  # scan 9's odometry
    assert [s.seq for s in out] == [k for k in range(40) if k != 9]
    assert a.stats.unusable["pose_jump"] == 1
    for s in out:
        assert s.pose.x_cm == pytest.approx(s.t_s * 50.0)


def test_odometry_that_is_re_zeroed_once_is_followed_after_one_scan():
    a = ScanAssembler(PB9_01)
    out = run(a, robot_stream(40, jump=lambda k: -5_000_000 if k >= 88 else 0))
    assert a.stats.unusable["pose_jump"] == 1 and len(out) == 39  # not every scan after it


def test_a_turn_faster_than_720_deg_per_s_is_rejected():
    a = ScanAssembler(PB9_01)
    frames = [odo(0), odo(20, 0, 0, 10_000), scan(0, 20),      # 500 deg/s: a robot can
              odo(40, 0, 0, 30_000), scan(1, 40), odo(60, 0, 0, 30_000)]  # 1000 deg/s: not
    out = run(a, frames)
    assert [s.seq for s in out] == [0] and a.stats.unusable["pose_jump"] == 1


def test_one_wild_time_stamp_costs_only_its_own_scan():
    a = ScanAssembler(PB9_01)
    out = run(a, robot_stream(40, wild_t_at=10))
    assert [s.seq for s in out] == [k for k in range(40) if k != 10]
    assert all(s.pose is not None for s in out)
    assert a.stats.held_poses == 0 and a.stats.without_pose == 0
    assert a.stats.unusable["time_jump"] == 1 and a.stats.dropped == 0


def test_a_wild_odometry_time_stamp_is_not_a_restart():
    a = ScanAssembler(PB9_01)
    frames = robot_stream(20)
    frames.insert(30, OdometryFrame(2**32 - 1, 0, 0, 0, 0, 0))
    out = run(a, frames)
    assert len(out) == 20 and a.stats.restarts == 0 and a.stats.unusable["time_jump"] == 1
    assert a.stats.held_poses == 0 and a.stats.without_pose == 0


def test_a_real_gap_in_device_time_is_kept():
    a = ScanAssembler(PB9_01)
    frames = robot_stream(10)
    later = [odo(60_000 + 20 * k, 2000) for k in range(3)] + [scan(10, 60_020), odo(60_060, 2000)]
    out = run(a, frames + later)
    assert [s.seq for s in out] == list(range(11)) and "time_jump" not in a.stats.unusable
    assert out[-1].pose.x_cm == 200.0 and out[-1].t_s == 60.02


def test_a_wild_time_stamp_at_the_end_of_the_stream_is_dropped():
    a = ScanAssembler(PB9_01)
    out = run(a, robot_stream(5) + [scan(5, 2**32 - 1)])
    assert len(out) == 5 and a.stats.unusable["time_jump"] == 1
