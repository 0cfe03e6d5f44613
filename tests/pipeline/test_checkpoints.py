"""The checkpointed mapper: exact seeks within a memory budget, no scan decoded twice."""

from __future__ import annotations

import numpy as np

from irmap_gui.core import kernels
from irmap_gui.core.mapper import Mapper
from irmap_gui.core.scan import Scan
from irmap_gui.core.spec import PB9_01
from irmap_gui.pipeline import CheckpointedMapper, ScanList
from irmap_gui.store.replay import Replay
from short_logs import straight_map


def test_checkpoints_stay_within_their_memory_budget_and_seek_exactly(short_log):
    replay = Replay(short_log)
    # checkpoints hold the mapped box only: the whole log's is the largest
    last = straight_map(short_log, len(replay))
    rows, cols = np.nonzero(last.counts)
    per = (np.ptp(rows) + 1) * (np.ptp(cols) + 1) * (last.log_odds.itemsize + last.counts.itemsize)
    assert per < last.log_odds.nbytes + last.counts.nbytes
    cm = CheckpointedMapper(lambda: Mapper(spec=PB9_01), replay, interval=10, budget_bytes=int(per * 2.5))
    cm.seek(len(replay))
    assert cm.checkpoint_bytes <= per * 2.5 + 1
    assert cm.interval > 10 and all(p % cm.interval == 0 for p in cm.checkpoint_positions)
    for k in (95, 17, 60, 3):
        cm.seek(k)
        np.testing.assert_array_equal(cm.mapper.grid.log_odds, straight_map(short_log, k).log_odds)
        np.testing.assert_array_equal(cm.mapper.grid.counts, straight_map(short_log, k).counts)


class _CountingReplay(Replay):
    """A real log's Replay that counts the scans it decodes."""

    decoded = 0

    def iter_scans(self, start=0, stop=None):
        for s in super().iter_scans(start, stop):
            self.decoded += 1
            yield s


def test_a_remap_and_a_seek_decode_no_scan_twice(short_log):
    replay = _CountingReplay(short_log)
    n = replay.n_scans
    cm = CheckpointedMapper(lambda: Mapper(spec=PB9_01), replay, interval=10)
    cm.seek(n)
    assert replay.decoded == n
    first = [replay.scan(i) for i in range(n)]
    cm.reset()  # new settings: everything is mapped again
    cm.seek(n)
    for k in (57, 3, 99):
        cm.seek(k)
    assert replay.decoded == n  # all from the decoded scans
    assert all(replay.scan(i) is first[i] for i in range(n))
    np.testing.assert_array_equal(cm.mapper.grid.log_odds, straight_map(short_log, 99).log_odds)
    # beyond the kept scans, the log is read again, in order and correctly
    few = _CountingReplay(short_log, cache_scans=20)
    for i in list(range(n)) + list(range(n)):
        s = few.scan(i)
        np.testing.assert_array_equal(s.ranges_cm, first[i].ranges_cm)
        assert s.seq == first[i].seq
    assert few.decoded == n + (n - 20)


def test_what_the_mapper_made_of_the_last_scan_is_kept_and_only_for_that_scan(short_log):
    replay = Replay(short_log)
    scans = [replay.scan(i) for i in range(5)]
    no_pose = Scan(seq=99, t_s=scans[1].t_s, ranges_cm=scans[1].ranges_cm, pose=None,
                   host_t_s=scans[1].host_t_s)
    cm = CheckpointedMapper(lambda: Mapper(spec=PB9_01), ScanList([scans[0], no_pose, scans[2]]))
    cm.step()
    ref = Mapper(spec=PB9_01)
    ref.step(scans[0].pose, scans[0].ranges_cm)
    np.testing.assert_array_equal(cm.last_corrected_cm, ref.last_corrected_cm)
    np.testing.assert_array_equal(cm.last_beam_kind, ref.last_beam_kind)
    assert (cm.last_beam_kind == kernels.BEAM_RETURN).any()
    cm.step()  # no pose: not mapped, so nothing of it to show
    assert cm.last_scan is no_pose and cm.last_corrected_cm is None and cm.last_beam_kind is None
    cm.step()
    ref.step(scans[2].pose, scans[2].ranges_cm)
    np.testing.assert_array_equal(cm.last_corrected_cm, ref.last_corrected_cm)
    cm.seek(0)  # a restored checkpoint has no last scan
    assert cm.last_scan is None and cm.last_corrected_cm is None and cm.last_beam_kind is None
