"""`tofg-model reproduce --budget smoke` end to end (about five minutes): every stage runs as its command,
RESULTS.md comes out with Tables I, III and IV and the commands, and a second run skips every stage."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest
from typer.testing import CliRunner

from tofg_cli.model import app
from tofg_model.experiments.reproduce import commands, stage_names


@pytest.mark.long
def test_smoke_reproduction_runs_end_to_end_and_resumes(tmp_path):
    out, results = tmp_path / "reproduce", tmp_path / "results"
    args = ["reproduce", "--budget", "smoke", "--out", str(out), "--results", str(results)]
    first = CliRunner().invoke(app, args)
    assert first.exit_code == 0, first.output
    text = (results / "RESULTS.md").read_text()
    assert "### Table III: trajectory prediction" in text and "### Table I: LaneGCN attention orders" in text
    assert "## Against the paper" in text and "## Commands, as run" in text
    converged = text.split("## Table III where the models have converged")[1].split("## Against the paper")[0]
    assert "#### Table III: trajectory prediction" in converged and "| tofg-gat | 1 / " in converged
    assert (results / "converge_curves.png").exists()
    assert "## Table IV: closed-loop planning" in text and "| M_prog2exp ratio |" in text
    planned = text.split("## Table IV: closed-loop planning")[1]
    assert "Planned by the planners trained for the closed loop" in planned
    assert "### The same drives, planned by the Table III checkpoints" in planned
    assert "### The same drives, planned after one DAgger iteration" in planned
    assert "DAgger iteration 2" not in planned  # the smoke budget runs one
    assert "### The same drives and planners, driven by nuPlan's controller" in planned
    assert "nuPlan's LQR tracker and kinematic bicycle" in planned
    assert planned.count("| M_prog2exp ratio |") == 4  # all four tables are there, not a placeholder
    assert (out / "planning_report" / "runs" / "tofg-gat" / "seed-0" / "best.pt").exists()
    relabelled = json.loads((out / "dagger" / "tofg-gat" / "seed-0" / "manifest.json").read_text())["shards"]
    assert sum(s["samples"] for s in relabelled if s["file"].startswith("dagger/")) > 0
    assert (out / "dagger_report" / "tofg-gat" / "seed-0" / "runs" / "tofg-gat" / "seed-0" / "best.pt").exists()
    perturbed = pl.read_parquet(out / "planning.parquet")
    assert (perturbed.filter(pl.col("split") == "train")["perturb_lateral_m"] != 0).sum() * 2 == \
        perturbed.filter(pl.col("split") == "train").height
    for stage in stage_names("smoke"):
        marker = json.loads((out / "_stages" / f"{stage}.json").read_text())
        assert f"| {stage} | `{' '.join(marker['command'])}` |" in text
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0, again.output
    assert all(f"== {stage}: done before" in again.output for stage in stage_names("smoke"))


def test_each_dagger_iteration_drives_the_last_ones_planner_and_adds_to_its_set():
    cpu = commands(Path("o"), "cpu", 2)
    first, second = cpu["dagger-lanegcn-1"], cpu["dagger2-lanegcn-1"]
    assert first[first.index("--checkpoint") + 1] == "o/planning_report/runs/lanegcn/seed-1/best.pt"
    assert first[first.index("--shards") + 1] == "o/planning_shards"
    assert first[first.index("--out") + 1] == "o/dagger/lanegcn/seed-1"
    assert cpu["compare-dagger-lanegcn-1"][2:6] == ["--shards", "o/dagger/lanegcn/seed-1", "--out",
                                                   "o/dagger_report/lanegcn/seed-1"]
    assert second[second.index("--checkpoint") + 1] == "o/dagger_report/lanegcn/seed-1/runs/lanegcn/seed-1/best.pt"
    assert second[second.index("--shards") + 1] == "o/dagger/lanegcn/seed-1"
    assert second[second.index("--out") + 1] == "o/dagger2/lanegcn/seed-1"
    lqr = cpu["simulate-lqr-1"]
    assert "o/dagger2_report/lanegcn/seed-1/runs/lanegcn/seed-1/best.pt" in lqr and "lqr" in lqr
    assert "dagger2-tofg-gat-0" not in commands(Path("o"), "smoke", 1)


def test_the_cpu_planners_learn_from_departures_and_the_smoke_world_skips_them():
    cpu = commands(Path("o"), "cpu", 2)
    assert cpu["mine-departures"] == ["tofg-data", "mine", "o/scenes", "--kind", "departure", "--anchor-offset-s", "-0.1",
                                      "--anchors-per-change", "3", "--anchor-spacing-s", "0.1",
                                      "--out", "o/departures.parquet"]
    assert cpu["split-departures"][2:] == ["o/departures.parquet", "--previous", "o/lane_changes.parquet",
                                           "--seed", "0"]
    assert cpu["perturb"][2:5] == ["o/lane_changes.parquet", "o/planning_random.parquet", "o/departures.parquet"]
    names = stage_names("cpu")
    assert names.index("split-planning") < names.index("mine-departures") < names.index("split-departures") \
        < names.index("perturb")
    # two minutes a log may hold no stop to leave, and split refuses an empty table
    assert "mine-departures" not in stage_names("smoke")
    assert "o/departures.parquet" not in commands(Path("o"), "smoke", 1)["perturb"]
