"""Write ``session_v1.irmap``, the committed first-version session fixture.

Run once, from the repository root, when the fixture is created:

    python tests/data/make_session_v1.py

It records 20 scans of the virtual robot in the bundled lecture room
(seed 1), maps them with the default mapper settings and saves the session.
The fixture must keep loading in every later irmap, so it is committed and
never regenerated after a format change: a format version 2 gets its own
fixture beside this one. ``session_v1.expected.json`` holds the figures the
test checks.
"""

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from irmap_gui.core.mapper import Mapper, MapperSettings  # noqa: E402
from irmap_gui.core.spec import PB9_01  # noqa: E402
from irmap_gui.device.simulator import VirtualRobot  # noqa: E402
from irmap_gui.store.irlog import LineRecorder, LogWriter  # noqa: E402
from irmap_gui.store.session import (Manifest, save_session, scans_from_log,  # noqa: E402
                                     session_from_run)

N_SCANS = 20


def record(path: Path) -> None:
    robot = VirtualRobot("lecture_room", seed=1)
    t0 = 1_765_660_000.0
    with LogWriter(path, {"port": "virtual", "world": "lecture_room"}, clock=lambda: t0) as w:
        rec = LineRecorder(w)
        w.write_event("connected", host_t_s=t0, port="virtual")
        seen = 0
        while seen < N_SCANS:
            data = robot.advance(0.04)
            seen += data.count(b"$SCAN")
            rec.feed(data, t0 + robot.t_s + 0.002)
        rec.flush(t0 + robot.t_s)


def main():
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "fixture.irlog"
        record(log)
        scans, _ = scans_from_log(log.read_bytes())
        mapper = Mapper(MapperSettings(), spec=PB9_01)
        mapped = [s for s in scans if s.pose is not None]
        for s in mapped:
            mapper.step(s.pose, s.ranges_cm)
        session = session_from_run(log, mapper, mapped, view={"zoom": 1.0})
    session.manifest = Manifest(app_version="0.1.0", created="2026-12-13T21:30:00Z",
                                notes="first-version fixture: 20 scans of the virtual lecture room")
    save_session(HERE / "session_v1.irmap", session)
    expected = {"scan_index": session.scan_index, "shape": list(session.log_odds.shape),
                "created": session.manifest.created,
                "log_odds_sum": float(session.log_odds.sum()),
                "counts_sum": int(session.counts.sum()), "log_bytes": len(session.log_bytes),
                "observed_cells": int(np.count_nonzero(session.counts))}
    (HERE / "session_v1.expected.json").write_text(json.dumps(expected, indent=2) + "\n")


if __name__ == "__main__":
    main()
