"""Claim 2's verdict text: the margins, and where no map could meet them."""

from irmap_gui.report.paper.experiment import MapRun
from irmap_gui.report.paper.verdicts import claim_bayes_direct


def _run(mapping, f1, precision):
    return MapRun("nn", mapping, "skip", {"f1": f1, "precision": precision, "surface_free_rate": 0.1}, f1, {})


def test_a_direct_map_near_perfect_is_named_as_the_reason():
    c = claim_bayes_direct(_run("bayes", 0.99, 0.99), _run("direct", 0.918, 0.85))
    assert not c.holds
    assert "No map can meet the F1 margin here" in c.line and "0.082" in c.line
    assert c.measured["f1_headroom_direct"] == 1.0 - 0.918


def test_with_room_to_lead_the_reason_is_not_given():
    fails = claim_bayes_direct(_run("bayes", 0.80, 0.80), _run("direct", 0.75, 0.70))
    holds = claim_bayes_direct(_run("bayes", 0.95, 0.95), _run("direct", 0.80, 0.70))
    assert not fails.holds and holds.holds
    assert "No map can" not in fails.line and "No map can" not in holds.line


def test_the_drift_comment_names_slam_where_it_differs_from_match():
    from types import SimpleNamespace

    import numpy as np

    from irmap_gui.report.paper.markdown_worlds import _drift_comment

    def run(scale, deg, pose, f1, shift=0.0):
        m = SimpleNamespace(scores={"f1": f1})
        return SimpleNamespace(odom_scale=scale, odom_drift_deg_per_m=deg, pose=pose, maps={"bayes": m},
                               poses=np.zeros((5, 3)) + shift, trajectory={"ape_rmse_cm": 1.0})

    runs = [run(0.0, 0.0, "odometry", 0.99), run(0.0, 0.0, "match", 0.91), run(0.0, 0.0, "slam", 0.988, 1.0),
            run(0.05, 2.0, "odometry", 0.2), run(0.05, 2.0, "match", 0.88), run(0.05, 2.0, "slam", 0.973, 1.0)]
    text = _drift_comment(runs)
    assert "0.988 on exact odometry (the odometry's own 0.990)" in text
    assert "0.973 at 5 %, 2 °/m" in text and "gives the same poses" not in text
    # slam equal to match everywhere: said so, and no slam figures
    same = [r if r.pose != "slam" else run(r.odom_scale, r.odom_drift_deg_per_m, "slam", 0.5) for r in runs]
    text = _drift_comment(same)
    assert "gives the same poses as `match` at every level" in text and "`slam` (the odometry" not in text
