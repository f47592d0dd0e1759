"""How tables name checkpoints: short where that is unambiguous, the whole path where two runs would
read the same (a breakdown or Table IV must never merge two runs into one column)."""

from __future__ import annotations

from tofg_model.checkpoint import checkpoint_labels
from tofg_model.simulation.run import planner_labels


def test_labels_are_short_unless_two_runs_would_read_the_same():
    runs = [("report/runs/tofg-gat/seed-0/best.pt", "tofg-gat"),
            ("planning_report/runs/tofg-gat/seed-0/best.pt", "tofg-gat"),
            ("report/runs/lanegcn/seed-0/best.pt", "lanegcn")]
    assert checkpoint_labels(runs) == ["tofg-gat (report/runs/tofg-gat/seed-0/best.pt)",
                                       "tofg-gat (planning_report/runs/tofg-gat/seed-0/best.pt)",
                                       "lanegcn (seed-0)"]
    assert checkpoint_labels(runs[2:]) == ["lanegcn (seed-0)"] and checkpoint_labels([]) == []


def test_planners_keep_reference_names_and_label_checkpoints_alike():
    class Saved:
        model_name = "hivt"

    specs = ("expert", "a/seed-1/best.pt", "idm", "b/seed-1/best.pt")
    assert planner_labels({"a/seed-1/best.pt": Saved(), "b/seed-1/best.pt": Saved()}, specs) == {
        "expert": "expert", "idm": "idm", "a/seed-1/best.pt": "hivt (a/seed-1/best.pt)",
        "b/seed-1/best.pt": "hivt (b/seed-1/best.pt)"}
