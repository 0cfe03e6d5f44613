"""The fast part of the robustness probes (the long part: benchmarks/robustness.py)."""

import sys

import pytest
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import probes  # noqa: E402


def test_session_damage_sweep(tmp_path):
    c = probes.damage_sweep(tmp_path, n_truncations=60, n_flips=150, seed=1)
    assert c["unhandled"] == 0, c.get("examples")
    assert c["wrong_loads"] == 0, c
    assert c["log_lost"] == 0, c.get("examples")
    assert c["outside_log"] > 100 and c["refused"] > 0


def test_hostile_archives(tmp_path):
    c = probes.hostile_probe(tmp_path, bomb_mb=16)
    assert c["unhandled"] == 0, c.get("examples")
    assert c["loaded"] == 0 and c["long_messages"] == 0, c


def test_a_20_mb_garbage_log_replays_in_bounded_memory_and_warnings(tmp_path):
    log = probes.garbage_log(tmp_path / "garbage.irlog", 20 << 20, short_lines=0.05)
    r = probes.replay_probe(log)
    assert r["unhandled"] == 0, r
    assert r["warning_lines"] <= 100, r
    assert r["problems"] > 1000 and r["events"] > r["events_kept"]
    # the goal, imports and all: 2 x the file + 200 MB
    assert r["peak_rss"] <= 2 * r["file_bytes"] + (200 << 20), r
    # and what the replay itself adds stays far below the file's size
    assert r["peak_rss"] - r["baseline_rss"] < 60 << 20, r


# -- decoder fuzz, the fast part (the long one: benchmarks/robustness.py --fuzz-only) --------
import random  # noqa: E402

import fuzz  # noqa: E402

_FAST_INPUTS = {"FrameDecoder": 2500, "ScipDecoder": 1200, "CARMEN": 400, "ROS": 80,
                "MCAP": 300, "SCIP": 200}


def test_every_decoder_and_reader_takes_a_few_thousand_hostile_inputs(tmp_path):
    ts = fuzz.targets(tmp_path)
    assert len(ts) == 6
    total = 0
    for t in ts:
        r = fuzz.run_target(t, inputs=_FAST_INPUTS[t.name.split()[0]], seed=3)
        total += r.inputs
        assert (r.unhandled, r.chunking, r.hangs) == (0, 0, 0), (t.name, r.examples)
    assert total > 4000


def test_the_fuzz_loop_reports_what_it_finds(tmp_path):
    def boom(data, rng):
        if data[:1] == b"x":
            raise IndexError("found")

    def chunky(data, rng):
        if len(data) % 2:
            raise fuzz.ChunkingDifference("odd")

    bad = fuzz.Target("boom", lambda rng: rng.choice([b"x", b"y"]), boom)
    r = fuzz.run_target(bad, inputs=200, save_dir=tmp_path / "found")
    assert r.unhandled > 0 and "IndexError: found" in r.examples[0]
    assert list((tmp_path / "found").iterdir())
    refused = fuzz.Target("refuses", lambda rng: b"x", boom, expected=(IndexError,))
    assert fuzz.run_target(refused, inputs=50).unhandled == 0
    odd = fuzz.Target("odd", lambda rng: rng.randbytes(rng.randrange(1, 5)), chunky)
    assert fuzz.run_target(odd, inputs=100).chunking > 0


def test_the_decoders_own_chunking_check_would_see_a_difference():
    from irmap_gui.device.protocol import FrameDecoder

    frames = fuzz._irmap_seeds()
    data = b"".join(frames[:5])
    # a decoder that loses the byte at each chunk boundary must be caught
    t = fuzz._irmap_target()
    orig = FrameDecoder.feed
    try:
        FrameDecoder.feed = lambda self, d: orig(self, d[1:] if len(d) < len(data) else d)
        try:
            t.run(data, random.Random(1))
        except fuzz.ChunkingDifference:
            pass
        else:
            raise AssertionError("a chunking difference went unseen")
    finally:
        FrameDecoder.feed = orig
    t.run(data, random.Random(1))


@pytest.mark.slow
def test_every_format_loads_and_replays_within_the_memory_goal(tmp_path):
    import memory

    rows = memory.memory_probe(memory.make_files(tmp_path, 0.5))
    assert [r["format"] for r in rows] == ["irlog", "session", "CARMEN", "ROS 2 bag", "MCAP"]
    for r in rows:
        assert r["unhandled"] == 0, r
        assert r["scans"] > 200, r
        assert r["peak_rss"] <= r["goal_bytes"], r
        assert r["peak_rss"] - r["baseline_rss"] < 60 << 20, r
