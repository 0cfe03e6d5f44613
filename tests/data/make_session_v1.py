"""Write ``session_v1.irmap``, the committed first-version session fixture.

Run once, from the repository root, when the fixture is (re)created:

    python tests/data/make_session_v1.py

The fixture must keep loading in every later irmap, so it is committed and
never regenerated after a format change: a format version 2 gets its own
fixture beside this one. ``session_v1.expected.json`` holds the figures the
test checks. The map is a small synthetic room (a box of walls, free inside);
the log is a few lines in the ``.irlog`` layout.
"""

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from irmap_gui.store.session import Manifest, Session, save_session  # noqa: E402


def build() -> Session:
    h, w = 24, 32
    log_odds = np.zeros((h, w))
    counts = np.zeros((h, w), np.uint32)
    log_odds[3:21, 3:29] = -2.0        # free floor inside the room
    counts[3:21, 3:29] = 7
    for sl in [(slice(2, 22), 2), (slice(2, 22), 29), (2, slice(2, 30)), (21, slice(2, 30))]:
        log_odds[sl] = 3.5              # walls
        counts[sl] = 11
    log_odds[8:11, 10:14] = 2.5         # a box
    n = 20
    t = np.arange(n) * 0.16
    traj = np.column_stack([t, 40.0 + 4.0 * np.arange(n), -60.0 + 0.0 * t, 0.05 * np.arange(n)])
    lines = []
    for i in range(n):
        lines.append(f"RX\t{1700000000.0 + 0.16 * i:.6f}\t$ODO,{160 * i},{400 + 40 * i},-600,"
                     f"{int(2865 * i)},0,0*0000")
        lines.append(f"RX\t{1700000000.0 + 0.16 * i + 0.01:.6f}\t$SCAN,{i},{160 * i},"
                     + ",".join(["1500"] * 91) + "*0000")
    log = ("\n".join(lines) + "\n").encode()
    return Session(
        log_bytes=log, log_odds=log_odds, counts=counts, cell_cm=5.0, x0_cm=0.0, y0_cm=0.0,
        trajectory=traj, scan_index=n,
        settings={"alpha": 0.1, "r_max_cm": 300.0, "cell_cm": 5.0, "mapping": "bayes",
                  "correction": "nn"},
        calibration=None, view={"zoom": 1.0},
        manifest=Manifest(app_version="0.1.0", created="2026-12-13T21:30:00Z",
                          notes="first-version fixture: a synthetic room"),
    )


def main():
    s = build()
    save_session(HERE / "session_v1.irmap", s)
    expected = {"scan_index": s.scan_index, "shape": list(s.log_odds.shape),
                "created": s.manifest.created, "log_odds_sum": float(s.log_odds.sum()),
                "counts_sum": int(s.counts.sum()), "log_bytes": len(s.log_bytes)}
    (HERE / "session_v1.expected.json").write_text(json.dumps(expected, indent=2) + "\n")


if __name__ == "__main__":
    main()
