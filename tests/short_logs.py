"""Small logs for the tests, and the map of a log mapped in one straight run."""

from __future__ import annotations

from pathlib import Path

from irmap_gui.core.spec import PB9_01

REPO = Path(__file__).resolve().parents[1]
SAMPLE_LOG = REPO / "sample_logs" / "lecture_room.irlog"


def write_short_log(path: Path, n_scans: int = 120) -> Path:
    """A log of the lecture room, recorded by the simulator faster than real time."""
    from irmap_gui.device.simulator import VirtualRobot
    from irmap_gui.device.world import World
    from irmap_gui.store.irlog import LineRecorder, LogWriter

    robot = VirtualRobot(World.load("lecture_room"), seed=3)
    t = 1_700_000_000.0
    with LogWriter(path, meta={"world": "lecture_room"}) as w:
        rec = LineRecorder(w)
        scans = 0
        while scans < n_scans:
            data = robot.advance(0.02)
            t += 0.02
            scans += data.count(b"$SCAN")
            rec.feed(data, t)
        rec.flush(t)
    return path


def straight_map(log_path, n_scans=None, settings=None):
    """The map of the first ``n_scans`` scans, mapped in one straight run (independent path)."""
    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.store.replay import Replay

    replay = Replay(log_path)
    mapper = Mapper(settings or MapperSettings(), spec=PB9_01)
    stop = replay.n_scans if n_scans is None else n_scans
    for scan in replay.iter_scans(0, stop):
        if scan.pose is not None:
            mapper.step(scan.pose, scan.ranges_cm, scan.t_s)
    return mapper.grid
