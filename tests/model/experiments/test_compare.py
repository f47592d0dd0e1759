"""`tofg-model compare` on tiny shards: one epoch of every model (tiny widths) gives every table,
the JSON and the picture; the LaneGCN order table appears only for lane-change scenarios."""

from __future__ import annotations

import json
import shutil

import polars as pl
import pytest
from typer.testing import CliRunner

from tofg_cli.model import app
from tofg_data.dataset.run import BuildConfig, build_shards
from tofg_data.mining.mine import MineConfig, mine, write_scenarios
from tofg_data.tofg.config import preset
from tofg_model.experiments.reproduce import commands, write_results
from tests.model.conftest import TINY_CONFIGS


@pytest.fixture(scope="module", params=["lane-change", "random"])
def shards(request, exact_scenes, tmp_path_factory):
    """A dozen anchors labelled with the kind under test, splits dealt in turn."""
    table = mine(exact_scenes, MineConfig(kind="random", spacing_s=3.0, seed=2)).scenarios.head(12)
    table = table.with_columns(pl.lit(request.param).alias("kind"),
                               pl.Series("split", [("train", "train", "val", "test")[i % 4] for i in range(len(table))]))
    root = tmp_path_factory.mktemp(f"compare-{request.param}")
    write_scenarios(table, root / "scenarios.parquet")
    build_shards(exact_scenes, root / "scenarios.parquet", root / "shards", BuildConfig(tofg=preset("fast")))
    return request.param, root / "shards"


@pytest.fixture(scope="module")
def report(shards, tmp_path_factory):
    """Every model trained with two seeds on the shards, the references beside them."""
    kind, path = shards
    out = tmp_path_factory.mktemp(f"report-{kind}")
    result = CliRunner().invoke(app, ["compare", "--shards", str(path), "--out", str(out), "--models", "all",
                                      "--budget", "smoke", "--epochs", "1", "--seeds", "0,1",
                                      "--model-configs", json.dumps(TINY_CONFIGS), "--device", "cpu",
                                      "--cache-dir", str(out / "cache")])
    assert result.exit_code == 0, result.output
    return out


def test_compare_writes_every_table_and_picture(shards, report) -> None:
    kind, out = shards[0], report
    markdown = (out / "compare.md").read_text()
    assert "## Table III" in markdown and ("## Table I:" in markdown) == (kind == "lane-change")
    for metric in ("ADE (m)", "AHE (rad)", "FDE (m)", "FHE (rad)", "minADE over proposals (m)", "parameters",
                   "training s / epoch", "inference ms / sample", "## Margin over the best reference predictor",
                   "## Training", " +- "):
        assert metric in markdown
    record = json.loads((out / "compare.json").read_text())
    models = ["tofg-gat", "lanegcn", "hivt", "mmtransformer", "lanegcn-a2a-first"]
    references = ["constant-velocity", "constant-turn-rate", "stationary"]
    assert [r["model"] for r in record["rows"]] == models + references
    assert record["split"] == "test" and record["table_i"] == (kind == "lane-change")
    assert record["config"]["seeds"] == [0, 1] and record["config"]["batch_size"] == 4
    rows = {r["model"]: r for r in record["rows"]}
    for name in models:
        row = rows[name]
        assert row["samples"] == 3 and row["parameters"] > 0 and row["inference_ms_per_sample"] > 0
        assert sorted(row["per_seed"]) == ["0", "1"] and all(len(c) == 1 for c in row["curves"].values())
        assert row["ade"] == pytest.approx(sum(s["ade"] for s in row["per_seed"].values()) / 2)
        assert all((out / "runs" / name / f"seed-{seed}" / "best.pt").is_file() for seed in (0, 1))
    # a number that is not one (no proposals: NaN) is JSON's null, never the literal NaN
    assert rows["tofg-gat"]["min_ade"] is None and rows["mmtransformer"]["min_ade"] <= rows["mmtransformer"]["ade"]
    assert all(rows[name]["train_s_per_epoch"] is None for name in references)
    for name in references:
        assert rows[name]["reference"] and rows[name]["parameters"] == 0 and rows[name]["spread"]["ade"] == 0
    assert rows["stationary"]["ade"] > rows["constant-velocity"]["ade"]
    for picture in ("compare.png", "curves.png", "compute.png"):
        assert (out / picture).read_bytes()[:4] == b"\x89PNG"
    for name in models:  # each seed's training seconds grow epoch by epoch, one value per epoch
        assert all(len(t) == len(rows[name]["curves"][seed]) and t[0] > 0 for seed, t in rows[name]["elapsed"].items())


def test_compare_names_an_unknown_model(shards, tmp_path) -> None:
    result = CliRunner().invoke(app, ["compare", "--shards", str(shards[1]), "--out", str(tmp_path / "r"),
                                      "--models", "tofg-gat,lanegnc"])
    assert result.exit_code == 2 and "unknown model(s) lanegnc" in result.output


def test_results_md_holds_the_tables_curves_and_commands(shards, report, tmp_path) -> None:
    """RESULTS.md from a finished reproduction folder (the stages' markers, shards and report)."""
    out = tmp_path / "reproduction"
    (out / "_stages").mkdir(parents=True)
    shutil.copytree(report, out / "report")
    shutil.copytree(shards[1], out / "shards")
    for stage, argv in commands(out, "smoke", 2).items():
        (out / "_stages" / f"{stage}.json").write_text(json.dumps({"command": argv, "seconds": 60.0}))
    path = write_results(out, "smoke", tmp_path / "results")
    text = path.read_text()
    assert text.startswith("# Reproduction of the paper's Tables I, III and IV (`make reproduce BUDGET=smoke`)")
    # no simulate records were made here: both Table IV sections say so, naming the folder they read
    assert "## Table IV: closed-loop planning (`tofg-model simulate`)\n\nNot in this folder: the stages that write " \
        "`simulate_planning/seed-*` have not run." in text
    assert "### The same drives, planned by the Table III checkpoints\n\nNot in this folder: the stages that " \
        "write `simulate/seed-*`" in text
    assert "### The same drives, planned after one DAgger iteration\n\nNot in this folder: the stages that " \
        "write `simulate_dagger/seed-*`" in text
    assert "## Table III where the models have converged (`--budget converge`)\n\nNot in this folder: the " \
        "`compare-converge` stage has not written `converge_report`." in text
    assert "Samples: train 6, val 3, test 3." in text and "Wall time of the whole reproduction" in text
    assert "### Table III: trajectory prediction" in text and ("### Table I:" in text) == (shards[0] == "lane-change")
    assert "### Margin over the best reference predictor" in text and "![validation ADE per epoch](curves.png)" in text
    assert "## Against the paper" in text and "| III | ADE |" in text and ("| I | ADE |" in text) == (shards[0] == "lane-change")
    assert "| compare | `tofg-model compare --shards" in text and "--budget smoke --seeds 0` | 60 |" in text
    for picture in ("compare.png", "curves.png"):
        assert (tmp_path / "results" / picture).read_bytes()[:4] == b"\x89PNG"
