"""The mapper settings panel: values, validation, debounced changes, calibration files."""

from __future__ import annotations

import math

import pytest

from irmap_gui.core.corrector import PAPER_CORRECTOR
from irmap_gui.core.mapper import MapperSettings
from irmap_gui.core.spec import MountPose, PB9_01
from irmap_gui.ui.settings_dock import SettingsPanel, settings_from_dict, settings_to_dict


@pytest.fixture
def panel(qtbot):
    p = SettingsPanel(debounce_ms=20)
    qtbot.addWidget(p)
    return p


def test_untouched_panel_gives_back_the_exact_settings(panel):
    # the default clamp (OctoMap's logit(0.12), logit(0.97)) is not a multiple of the spin step
    s, err = panel.validated()
    assert err is None and s == MapperSettings()


def test_edits_arrive_once_after_they_settle(qtbot, panel):
    got = []
    panel.settings_changed.connect(lambda s, c, spec: got.append((s, c, spec)))
    panel.alpha.setValue(0.2)
    panel.r_max.setValue(250.0)
    panel.mapping.setCurrentIndex(panel.mapping.findData("direct"))
    panel.correction.setCurrentIndex(panel.correction.findData("raw"))
    qtbot.waitUntil(lambda: len(got) == 1, timeout=5000)
    s, corrector, spec = got[0]
    assert (s.alpha, s.r_max_cm, s.mapping, s.correction) == (0.2, 250.0, "direct", "raw")
    assert corrector is PAPER_CORRECTOR
    assert s.clamp_logodds == MapperSettings().clamp_logodds  # untouched fields unchanged


def test_mounting_pose_in_degrees(qtbot, panel):
    got = []
    panel.settings_changed.connect(lambda s, c, spec: got.append(s))
    panel.mount_theta.setValue(90.0)
    qtbot.waitUntil(lambda: len(got) > 0, timeout=5000)
    assert got[-1].mount == MountPose(12.0, 0.0, math.radians(90.0))


def test_an_invalid_value_is_named_and_not_sent(qtbot, panel):
    got = []
    panel.settings_changed.connect(lambda *a: got.append(a))
    panel.mount_x.setValue(180.0)
    panel.mount_y.setValue(-180.0)
    assert "mount" in panel.status_label.text()
    assert not panel._debounce.isActive()  # nothing is on its way
    assert got == []


def test_the_deskew_box_shows_and_sends_the_setting(qtbot, panel):
    assert panel.deskew.isChecked() == MapperSettings().deskew
    got = []
    panel.settings_changed.connect(lambda s, c, spec: got.append(s))
    panel.deskew.setChecked(not MapperSettings().deskew)
    qtbot.waitUntil(lambda: len(got) == 1, timeout=5000)
    assert got[0].deskew is (not MapperSettings().deskew)
    panel.set_settings(MapperSettings(deskew=False))
    assert not panel.deskew.isChecked() and panel.validated()[0].deskew is False


def test_set_settings_round_trip(panel):
    s = MapperSettings(cell_cm=10.0, size_cm=2000.0, alpha=0.05, r_max_cm=280.0,
                       clamp_logodds=(-4.0, 4.0), mapping="inverse", correction="raw",
                       mount=MountPose(5.0, 1.0, 0.1))
    panel.set_settings(s)
    got, err = panel.validated()
    assert err is None and got == s
    assert settings_from_dict(settings_to_dict(s)) == s
    assert settings_from_dict({"alpha": "nonsense"}) == MapperSettings()  # bad saved values: defaults


def test_load_a_calibration_file(qtbot, tmp_path, panel):
    from irmap_gui.core.calibration import Calibration, CalibrationTable

    import numpy as np

    d = np.arange(10.0, 310.0, 10.0)
    table = CalibrationTable(d, d + 1.0, 0.0001 * d * d + 0.5, np.full(d.shape, 200))
    cal = Calibration(PAPER_CORRECTOR, (0.0002, -0.001, 0.6), table)
    path = tmp_path / "cal.json"
    cal.save(path)
    got = []
    panel.settings_changed.connect(lambda s, c, spec: got.append(spec))
    assert panel.load_calibration(path)
    qtbot.waitUntil(lambda: len(got) > 0, timeout=5000)
    assert tuple(got[-1].sigma_coeffs) == (0.0002, -0.001, 0.6)
    assert "cal.json" in panel.calibration_label.text()


def test_a_bad_calibration_file_is_reported_and_changes_nothing(qtbot, tmp_path, panel):
    bad = tmp_path / "broken.json"
    bad.write_text('{"format": "irmap-calibration", "version": 1, "corrector": {"W1": [1, 2]}}')
    errors = []
    panel.error_occurred.connect(errors.append)
    assert not panel.load_calibration(bad)
    assert len(errors) == 1 and "broken.json" in errors[0]
    assert panel.corrector is PAPER_CORRECTOR and panel.calibration is None


def test_the_user_settings_are_never_touched_by_tests(qapp, monkeypatch):
    import os
    import tempfile

    from irmap_gui.ui.settings_store import SettingsStore

    monkeypatch.setenv("IRMAP_NO_USER_SETTINGS", "1")
    store = SettingsStore()
    assert store.path.startswith(tempfile.gettempdir())
    assert not store.path.startswith(os.path.expanduser("~/.config"))
    store.add_recent_file("/tmp/a.irlog")
    assert SettingsStore().recent_files() == []  # each one is fresh


def test_the_dock_names_the_sensor_profile_in_use(qtbot):
    from irmap_gui.core.sensors import load_sensor
    from irmap_gui.ui.settings_dock import SettingsPanel

    panel = SettingsPanel()
    qtbot.addWidget(panel)
    assert "PB9-01 (pb9-01): 91 beams" in panel.sensor_label.text()
    urg = load_sensor("urg-04lx")
    panel.set_sensor(urg)
    assert "urg-04lx" in panel.sensor_label.text() and "682 beams" in panel.sensor_label.text()
    assert panel.spec().n_beams == 682 and panel.spec().name == "urg-04lx"


def test_the_pose_choice_reaches_the_pipeline_and_maps_again(qtbot, tmp_path, short_log):
    from PySide6.QtCore import QThread

    from conftest import TIMEOUT_MS
    from irmap_gui.core.settings import POSE_LABELS
    from irmap_gui.ui.worker import MappingWorker, WorkerCommands

    panel = SettingsPanel(debounce_ms=20)
    qtbot.addWidget(panel)
    assert [panel.pose.itemText(i) for i in range(panel.pose.count())] == list(POSE_LABELS.values())
    worker = MappingWorker(spec=PB9_01, recordings_dir=tmp_path)
    thread = QThread()
    worker.moveToThread(thread)
    thread.started.connect(worker.start)
    worker.finished.connect(thread.quit)
    thread.start()
    try:
        cmds = WorkerCommands()
        worker.connect_commands(cmds)
        panel.settings_changed.connect(cmds.apply_settings)
        p = worker.pipeline
        cmds.open_log.emit(short_log)
        cmds.seek.emit(120)
        qtbot.waitUntil(lambda: p.position == 120 and p.idle, timeout=TIMEOUT_MS)
        assert p.pose_stage.resolved_pose == "odometry"
        jobs = []
        worker.job_progress.connect(lambda kind, a, b: jobs.append(kind))
        panel.pose.setCurrentIndex(panel.pose.findData("match"))
        qtbot.waitUntil(lambda: p.settings.pose == "match", timeout=TIMEOUT_MS)
        qtbot.waitUntil(lambda: p.position == 120 and p.idle and p.pose_stage is not None
                        and p.pose_stage.resolved_pose == "match", timeout=TIMEOUT_MS)
        qtbot.waitUntil(lambda: "remap" in jobs, timeout=TIMEOUT_MS)
        assert p.pose_stage.stats.scans == 120
    finally:
        worker.request_stop()
        thread.quit()
        thread.wait(TIMEOUT_MS)


def test_the_map_view_draws_both_paths_with_a_legend(qtbot):
    import numpy as np

    from irmap_gui.core.scan import Pose
    from irmap_gui.core.snapshot import MapSnapshot
    from irmap_gui.ui.map_view import MapView

    view = MapView()
    qtbot.addWidget(view)
    view.resize(400, 300)
    view.show()
    path = np.column_stack([np.linspace(0, 300, 50), np.linspace(0, 100, 50)])
    odo = path + [0.0, 30.0]

    def snap(version, odometry):
        return MapSnapshot(version=version, scan_index=50, log_odds=np.zeros((40, 60)),
                           counts=np.zeros((40, 60), dtype=np.uint32), cell_cm=5.0, x0_cm=0.0,
                           y0_cm=200.0, pose=Pose(300.0, 100.0, 0.0), trajectory=path,
                           odometry_trajectory=odometry)

    def points(curve):
        x = curve.getData()[0]
        return 0 if x is None else len(x)

    view.set_snapshot(snap(1, odo))
    qtbot.waitUntil(lambda: points(view.odometry_curve) > 0, timeout=5000)
    assert points(view.trajectory_curve) > 0
    assert view.path_legend.isVisible()
    assert view.odometry_curve.opts["pen"].style() != view.trajectory_curve.opts["pen"].style()
    # odometry only (no pose stage): one path, no legend
    view.set_snapshot(snap(2, None))
    qtbot.waitUntil(lambda: not view.path_legend.isVisible(), timeout=5000)
    assert points(view.odometry_curve) == 0 and points(view.trajectory_curve) > 0


def test_the_virtual_robot_entry_offers_the_worlds_and_odometry_errors(qtbot):
    from irmap_gui.device.link import virtual_world
    from irmap_gui.ui.connection_panel import ConnectionPanel

    panel = ConnectionPanel()
    qtbot.addWidget(panel)
    worlds = [(panel.port_combo.itemData(i) or {}).get("world") for i in range(panel.port_combo.count())]
    for w in ("lecture_room", "office_thin", "corridor_doors", "cluttered_lab", "loop_ring", "calibration_rig"):
        assert w in worlds
        virtual_world(w)  # every one offered loads
    panel.select_port("virtual:loop_ring")
    assert panel.odom_scale.isEnabled()
    panel.odom_scale.setValue(2.0)
    panel.odom_drift.setValue(1.0)
    spec = panel.port_spec()
    assert spec["world"] == "loop_ring" and spec["odom_scale"] == 0.02 and spec["odom_drift"] == 1.0
    robot = virtual_world("loop_ring", spec["odom_scale"], spec["odom_drift"]).robot
    assert robot["odometry_scale"] == 0.02 and robot["odometry_drift_deg_per_m"] == 1.0


def test_the_link_health_shows_the_match_score_and_fallbacks(qtbot):
    from irmap_gui.ui.status import LinkHealth

    health = LinkHealth()
    qtbot.addWidget(health)
    health.update_stats({"mode": "replay"})
    assert health.labels["match_score"].text() == "—"
    health.update_stats({"pose": {"mode": "match", "last_score": 0.83, "mean_score": 0.79,
                                  "fallbacks": {"ill_constrained": 2, "poor": 1},
                                  "last_verdict": "ill_constrained", "last_reason": "one wall in view",
                                  "loop_closures": 0}})
    assert health.labels["pose"].text() == "match"
    assert health.labels["match_score"].text() == "0.83 (mean 0.79)"
    assert health.labels["match_fallbacks"].text() == "3"
    assert "one wall in view" in health.labels["match_fallbacks"].toolTip()
    health.update_stats({"pose": {"mode": "slam", "optimising": True, "last_score": None,
                                  "mean_score": None, "fallbacks": {}}})
    assert "closing loops" in health.labels["pose"].text()
    health.update_stats({"pose": {"mode": "odometry", "fallbacks": {}}})
    assert health.labels["match_score"].text() == "—" and health.labels["match_fallbacks"].text() == "—"


def test_set_pose_shows_and_sends_the_pose_at_once_and_refuses_nonsense(panel):
    got = []
    panel.settings_changed.connect(lambda s, c, spec: got.append(s))
    panel.alpha.setValue(0.2)  # an edit not yet sent goes with it
    panel.set_pose("slam")
    assert panel.pose.currentData() == "slam"
    assert len(got) == 1 and got[0].pose == "slam" and got[0].alpha == 0.2
    assert not panel._debounce.isActive()
    with pytest.raises(ValueError, match="pose"):
        panel.set_pose("sideways")
    assert panel.pose.currentData() == "slam"


def test_the_app_parses_pose_and_refuses_an_unknown_one(capsys):
    from irmap_gui.ui.app import build_parser

    assert build_parser().parse_args(["--replay", "x.irlog", "--pose", "match"]).pose == "match"
    assert build_parser().parse_args([]).pose is None
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--pose", "sideways"])
    assert "--pose" in capsys.readouterr().err
