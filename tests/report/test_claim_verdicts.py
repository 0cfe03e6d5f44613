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
