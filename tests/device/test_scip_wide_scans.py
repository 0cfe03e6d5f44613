"""Scans wider than one wire frame (a URG's 682 beams) in an ``.irlog``: ``$SCANP`` parts,
joined by the decoder, bounded by the sensor's beam count; a converted URG log replays
and maps like the original."""

from __future__ import annotations

import numpy as np
import pytest

from irmap_gui.core.mapper import Mapper, MapperSettings
from irmap_gui.core.spec import PB9_01
from irmap_gui.device import protocol as P
from irmap_gui.device.virtual_urg import VirtualUrg
from irmap_gui.pipeline.sources import open_log_source
from irmap_gui.store.readers.base import ReadLog
from irmap_gui.store.readers.to_irlog import rounded_scans, write_irlog
from tests.device.test_scip_run_frame import _urg_scans

WIDE = tuple(int(v) for v in np.random.default_rng(1).integers(0, 65536, 682))


def test_a_wide_scan_goes_as_parts_each_within_a_frame_and_comes_back_whole():
    data = P.encode_scan_frames(7, 1234, WIDE)
    lines = data.splitlines(keepends=True)
    assert len(lines) == -(-682 // P.PART_BEAMS) and all(x.startswith(b"$SCANP,7,1234,") for x in lines)
    assert max(map(len, lines)) <= P.MAX_FRAME_BYTES
    for chunk in (1, 13, len(data)):
        dec = P.FrameDecoder(max_beams=682)
        got = [f for i in range(0, len(data), chunk) for f in dec.feed(data[i:i + chunk])]
        assert got == [P.ScanFrame(7, 1234, WIDE)] and dec.stats.bad_frames == 0
        assert dec.stats.frames == {"SCAN": 1}


def test_a_scan_that_fits_one_frame_is_the_scan_frame_it_always_was():
    r = tuple(range(91))
    assert P.encode_scan_frames(3, 4, r) == P.encode_scan(3, 4, r)


def test_the_parts_are_bounded_by_the_sensors_beam_count():
    frames, stats = P.decode_all(P.encode_scan_frames(1, 2, WIDE), max_beams=681)
    assert frames == [] and stats.rejected["too_many_beams"] == len(P.encode_scan_frames(1, 2, WIDE).splitlines())
    assert P.FrameDecoder().max_beams == 91  # the PB9-01 unless told


def test_a_missing_or_foreign_part_loses_only_its_scan():
    lines = P.encode_scan_frames(1, 2, WIDE).splitlines(keepends=True)
    other = P.encode_scan_frames(2, 102, WIDE)
    frames, stats = P.decode_all(lines[0] + lines[2] + other, max_beams=682)
    assert frames == [P.ScanFrame(2, 102, WIDE)] and stats.rejected["bad_part"] >= 1
    frames, stats = P.decode_all(b"".join(lines[:-1]), max_beams=682)  # the log ends mid-scan
    assert frames == [] and stats.rejected == {"truncated": 1}


def test_a_checkpoint_keeps_a_scan_half_read():
    data = P.encode_scan_frames(1, 2, WIDE)
    k = data.index(b"$SCANP", 10)
    dec = P.FrameDecoder(max_beams=682)
    assert dec.feed(data[:k]) == []
    fresh = P.FrameDecoder(max_beams=682)
    fresh.set_state(dec.get_state())
    assert fresh.feed(data[k:]) == [P.ScanFrame(1, 2, WIDE)]


def test_a_converted_urg_log_replays_and_maps_like_the_original(tmp_path):
    urg = VirtualUrg("lecture_room", seed=2)
    scans = _urg_scans(urg, 25)
    log = ReadLog(tmp_path / "urg.log", "scip2", urg.spec, scans, [])
    out = tmp_path / "urg.irlog"
    assert write_irlog(log, out) == 25
    back = open_log_source(out, PB9_01)
    assert back.spec == urg.spec and len(back) == 25 and not back.device_problems
    assert back.bad_frames == 0
    got, want = list(back.iter_scans()), rounded_scans(log)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a.ranges_cm, b.ranges_cm)
        assert a.pose == b.pose
    maps = []
    for run in (got, want):
        m = Mapper(MapperSettings(correction="raw", r_max_cm=urg.spec.r_max_cm), spec=urg.spec)
        for s in run:
            m.step(s.pose, s.ranges_cm)
        maps.append(m.grid.log_odds)
    np.testing.assert_array_equal(*maps)


def test_more_beams_than_the_wire_carries_are_refused(tmp_path):
    from dataclasses import replace

    from irmap_gui.errors import UserError

    urg = VirtualUrg("lecture_room", seed=2)
    spec = replace(urg.spec, n_beams=P.MAX_BEAMS + 1, first_angle_deg=-180.0, angular_step_deg=0.05)
    log = ReadLog(tmp_path / "w.log", "scip2", spec, [], [])
    with pytest.raises(UserError, match="do not fit"):
        write_irlog(log, tmp_path / "w.irlog")
