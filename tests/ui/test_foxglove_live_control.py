"""The Serve-to-Foxglove action: off by default, starts and stops a loopback server."""

import socket

import numpy as np

from irmap_gui.core.snapshot import MapSnapshot
from irmap_gui.ui.foxglove_live_control import LiveFoxgloveControl


def test_toggle_starts_and_stops_on_loopback(qtbot):
    ctl = LiveFoxgloveControl(port=0)
    assert not ctl.action.isChecked() and not ctl.running
    snap = MapSnapshot(version=1, scan_index=0, log_odds=np.zeros((4, 4)),
                       counts=np.zeros((4, 4), np.uint32), cell_cm=5.0, x0_cm=0.0, y0_cm=0.0)
    assert ctl.push(snap) is False
    with qtbot.waitSignal(ctl.status_changed, timeout=5000) as b:
        ctl.action.setChecked(True)
    assert ctl.running and "ws://127.0.0.1:" in b.args[0]
    port = ctl.server.port
    socket.create_connection(("127.0.0.1", port), timeout=5).close()
    with qtbot.waitSignal(ctl.status_changed, timeout=5000) as b:
        ctl.action.setChecked(False)
    assert not ctl.running and "stopped" in b.args[0]


def test_port_in_use_unchecks_and_reports(qtbot):
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", 0))
    blocker.listen(1)
    try:
        ctl = LiveFoxgloveControl(port=blocker.getsockname()[1])
        with qtbot.waitSignal(ctl.failed, timeout=5000) as b:
            ctl.action.setChecked(True)
        assert str(blocker.getsockname()[1]) in b.args[0]
        assert not ctl.action.isChecked() and not ctl.running
    finally:
        blocker.close()
