"""The port list's virtual URG-04LX (with its odometry port) maps scans live."""

from irmap_gui.core.spec import PB9_01
from irmap_gui.pipeline import Pipeline
from tests.polling import wait_until


def test_virtual_urg_entry_maps_scans_live(tmp_path):
    events = []
    pipe = Pipeline(spec=PB9_01, recordings_dir=tmp_path, on_event=lambda name, *a: events.append((name, a)))
    try:
        pipe.open_port({"kind": "virtual_urg", "world": "lecture_room"})
        assert ("connected", ("Virtual URG-04LX — lecture room (with odometry)",)) in events, events
        assert pipe.spec.name == "urg-04lx"
        assert pipe._settings.correction == "raw" and pipe._settings.r_max_cm == 560.0
        received = lambda: [a[0] for n, a in events if n == "scan_received"]  # noqa: E731
        assert wait_until(lambda: len(received()) >= 8 and pipe._cm.position >= 5, 30.0,
                          step=pipe.pump), [n for n, _ in events][-20:]
        scans = received()
        assert all(s.ranges_cm.shape == (682,) for s in scans)
        assert sum(s.pose is not None for s in scans) >= len(scans) - 2   # odometry combined
        assert (pipe._cm.mapper.grid.log_odds != 0).sum() > 1000           # the map grows
    finally:
        pipe.close()
    # a start-up step's reply late on a loaded machine is said and passed over (the link goes on)
    errors = [a[0] for n, a in events if n == "error_occurred" and not a[0].startswith("no answer to")]
    assert not errors, errors


def _map_from_urg_port(tmp_path, odometry: bool):
    """Connect ``kind: "urg"`` to a virtual URG's pty (and its odometry pty) like a real port."""
    from irmap_gui.device.virtual_urg import start_pty

    events = []
    runner = start_pty("lecture_room", seed=0, odometry=odometry)
    pipe = Pipeline(spec=PB9_01, recordings_dir=tmp_path, on_event=lambda name, *a: events.append((name, a)))
    try:
        pipe.open_port({"kind": "urg", "port": str(runner.path),
                        "odom_port": str(runner.odom_path) if odometry else None,
                        "sensor": "urg-04lx"})
        assert [a for n, a in events if n == "connected"], events
        assert pipe.spec.name == "urg-04lx" and pipe._settings.correction == "raw"
        received = lambda: [a[0] for n, a in events if n == "scan_received"]  # noqa: E731
        assert wait_until(lambda: len(received()) >= 8 and pipe._cm.position >= 5, 30.0,
                          step=pipe.pump), [n for n, _ in events][-20:]
        scans = received()
        assert all(s.ranges_cm.shape == (682,) for s in scans)
        assert (pipe._cm.mapper.grid.log_odds != 0).sum() > 1000
        with_pose = sum(s.pose is not None for s in scans)
        resolved = pipe.pose_stage.resolved_pose if pipe.pose_stage is not None else None
        pipe.close_port()
        mapped = len(pipe._source)  # the scans still waiting for odometry are mapped on close
    finally:
        pipe.close()
        runner.stop()
    errors = [a[0] for n, a in events if n == "error_occurred" and not a[0].startswith("no answer to")]
    assert not errors, errors
    _check_recording(events, mapped, odometry)
    return scans, with_pose, resolved


def _check_recording(events, mapped: int, odometry: bool) -> None:
    """The connection was recorded like a robot's, into a log ``irmap record --scip`` would write."""
    from irmap_gui.store.irlog import read_log
    from irmap_gui.store.readers import open_log_file

    rec = [a for n, a in events if n == "recording_changed"]
    assert rec[0][0] is True and rec[-1][0] is False and rec[0][1] == rec[-1][1], rec
    path = rec[-1][1]
    assert ("message_logged", ("info", f"recording saved: {path}")) in events
    log = read_log(path)
    assert log.meta["protocol"] == "scip2" and not log.problems
    assert ("odom_port" in log.meta) == odometry
    sent = [r.data for r in log.records if r.kind == "TX"]
    assert sent[0] == b"SCIP2.0\n" and b"PP\n" in sent and sent[-1] == b"QT\n"
    assert (b"$CMD,START*F481\r\n" in sent) == odometry   # the robot was asked to stream
    # every RX record is one whole line of one port: none glues the two streams together
    rx = [r.data for r in log.records if r.kind == "RX"]
    assert all(d.endswith(b"\n") for d in rx[:-1]) and not any(b"$" in d[1:] for d in rx)
    replay = open_log_file(path, None)
    assert replay.format == "scip2" and replay.spec.name == "urg-04lx"
    assert abs(len(replay) - mapped) <= 1, (len(replay), mapped)
    with_pose = sum(s.pose is not None for s in replay.scans)
    assert with_pose >= len(replay) - 2 if odometry else with_pose == 0


def test_real_urg_port_with_odometry_port_maps_at_odometry(tmp_path):
    scans, with_pose, resolved = _map_from_urg_port(tmp_path, odometry=True)
    assert with_pose >= len(scans) - 2
    assert resolved == "odometry"


def test_real_urg_port_without_odometry_maps_at_matched_poses(tmp_path):
    scans, with_pose, resolved = _map_from_urg_port(tmp_path, odometry=False)
    assert with_pose == 0          # the scanner alone carries no pose...
    assert resolved == "match"     # ...so ``auto`` places the scans by matching


def test_urg_port_that_cannot_be_opened_says_so(tmp_path):
    events = []
    pipe = Pipeline(spec=PB9_01, recordings_dir=tmp_path, on_event=lambda name, *a: events.append((name, a)))
    try:
        missing = str(tmp_path / "ttyACM9")
        pipe.open_port({"kind": "urg", "port": missing, "odom_port": None, "sensor": "urg-04lx"})
        errors = [a[0] for n, a in events if n == "error_occurred"]
        assert errors and missing in errors[0], events
        assert ("disconnected", (errors[0], False)) in events
        assert not [n for n, _ in events if n in ("connected", "reconnecting")]
        pipe.pump()
        assert not [n for n, _ in events if n == "reconnecting"]
    finally:
        pipe.close()
    assert not list(tmp_path.rglob("*.irlog"))  # nothing recorded for a port never opened


def test_urg_port_pulled_and_put_back_maps_on(tmp_path):
    """A URG speaks only when asked: after a reconnect the irmap listen window must not apply."""
    from irmap_gui.device.virtual_urg import start_pty

    link_path = tmp_path / "ttyACM0"
    events = []
    runner = start_pty("lecture_room", link=link_path)
    pipe = Pipeline(spec=PB9_01, recordings_dir=tmp_path, reconnect_interval_s=0.05,
                    on_event=lambda name, *a: events.append((name, a)))
    received = lambda: [a[0] for n, a in events if n == "scan_received"]  # noqa: E731
    try:
        pipe.open_port({"kind": "urg", "port": str(link_path), "odom_port": None})
        assert wait_until(lambda: len(received()) >= 2, 30.0, step=pipe.pump)
        runner.stop()                                             # the cable is pulled
        assert wait_until(lambda: any(n == "reconnecting" for n, _ in events), 30.0, step=pipe.pump)
        runner = start_pty("lecture_room", link=link_path)        # and put back
        n = len(received())
        assert wait_until(lambda: len([a for nm, a in events if nm == "connected"]) >= 2, 30.0,
                          step=pipe.pump), [nm for nm, _ in events][-20:]
        from irmap_gui.device.link import LISTEN_S

        # on past the irmap protocol's listen window, with scans still coming
        t_end = pipe._now() + LISTEN_S + 0.5
        assert wait_until(lambda: pipe._now() > t_end and len(received()) >= n + 5, 30.0,
                          step=pipe.pump), [nm for nm, _ in events][-20:]
        assert pipe._link_up
        assert ("drive_state_changed", (True,)) not in events   # a scanner is not driven
    finally:
        pipe.close()
        runner.stop()
    errors = [a[0] for n, a in events if n == "error_occurred" and not a[0].startswith("no answer to")]
    assert not errors, errors


def test_a_urg_recording_that_cannot_be_written_stops_and_mapping_goes_on(tmp_path):
    """As for the robot: the error is said, the recording ends, the map keeps growing."""
    from irmap_gui.device.virtual_urg import start_pty

    events = []
    runner = start_pty("lecture_room", seed=0, odometry=False)
    pipe = Pipeline(spec=PB9_01, recordings_dir=tmp_path,
                    on_event=lambda name, *a: events.append((name, a)))
    try:
        pipe.open_port({"kind": "urg", "port": str(runner.path), "odom_port": None})
        assert wait_until(lambda: len(pipe._source) >= 2, 30.0, step=pipe.pump)

        def full_disk(*_a, **_k):
            raise OSError(28, "No space left on device")

        pipe._recorder.rx = full_disk
        assert wait_until(lambda: pipe._recorder is None, 30.0, step=pipe.pump)
        n = len(pipe._source)
        assert wait_until(lambda: len(pipe._source) >= n + 3, 30.0, step=pipe.pump)
        assert pipe._link_up
    finally:
        pipe.close()
        runner.stop()
    errors = [a[0] for name, a in events if name == "error_occurred"]
    assert any(e.startswith("recording stopped: ") and "No space left" in e for e in errors), errors
    rec = [a for name, a in events if name == "recording_changed"]
    assert rec[0][0] is True and rec[1][0] is False and len(rec) == 2


def test_a_robot_link_after_a_urg_maps_with_the_apps_sensor_again(tmp_path):
    """The URG's profile, raw readings and R_max are the URG's: the robot gets the app's back."""
    events = []
    pipe = Pipeline(spec=PB9_01, recordings_dir=tmp_path,
                    on_event=lambda name, *a: events.append((name, a)))
    try:
        app_spec, app_settings = pipe.spec, pipe._settings
        pipe.open_port({"kind": "virtual_urg", "world": "lecture_room"})
        used = [a for n, a in events if n == "sensor_in_use"]
        assert used[-1][0].name == "urg-04lx" and used[-1][1].correction == "raw"
        pipe.open_port({"kind": "virtual", "world": "lecture_room"})
        assert pipe.spec is app_spec and pipe._settings == app_settings
        used = [a for n, a in events if n == "sensor_in_use"]
        assert used[-1] == (app_spec, app_settings)
        assert wait_until(lambda: len(pipe._source) >= 3, 30.0, step=pipe.pump)
        assert pipe._source.scan(0).ranges_cm.shape == (app_spec.n_beams,)
    finally:
        pipe.close()
