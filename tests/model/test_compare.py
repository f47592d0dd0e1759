"""`tofg-model compare` on tiny shards: one epoch of every model (tiny widths) gives every table,
the JSON and the picture; the LaneGCN order table appears only for lane-change scenarios."""

from __future__ import annotations

import json

import polars as pl
import pytest
from typer.testing import CliRunner

from cli.model import app
from tofg_data.build.run import BuildConfig, build_shards
from tofg_data.mining.mine import MineConfig, mine, write_scenarios
from tofg_data.tofg.config import preset

TINY = {
    "tofg-gat": {"hidden": 16, "embed_hidden": 16, "decoder_hidden": 16, "heads": 2},
    "lanegcn": {"hidden": 16, "actor_channels": [8, 16], "actor_blocks": 1, "map_blocks": 1, "attention_layers": 1},
    "lanegcn-a2a-first": {"hidden": 16, "actor_channels": [8, 16], "actor_blocks": 1, "map_blocks": 1,
                          "attention_layers": 1},
    "hivt": {"hidden": 16, "heads": 2, "temporal_layers": 1, "global_layers": 1, "dropout": 0.0},
    "mmtransformer": {"hidden": 16, "heads": 2, "ffn": 32, "motion_encoder_layers": 1, "motion_decoder_layers": 1,
                      "lane_decoder_layers": 1, "subgraph_hidden": 8, "position_hidden": 8, "confidence_hidden": 8},
}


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


def test_compare_writes_every_table_and_picture(shards, tmp_path) -> None:
    kind, path = shards
    out = tmp_path / "report"
    result = CliRunner().invoke(app, ["compare", "--shards", str(path), "--out", str(out), "--models", "all",
                                      "--epochs", "1", "--lr", "1e-3", "--model-configs", json.dumps(TINY),
                                      "--device", "cpu", "--cache-dir", str(tmp_path / "cache")])
    assert result.exit_code == 0, result.output
    markdown = (out / "compare.md").read_text()
    assert "## Table III" in markdown and ("## Table I:" in markdown) == (kind == "lane-change")
    for metric in ("ADE (m)", "AHE (rad)", "FDE (m)", "FHE (rad)", "parameters", "training s / epoch",
                   "inference ms / sample"):
        assert metric in markdown
    record = json.loads((out / "compare.json").read_text())
    assert [r["model"] for r in record["rows"]] == ["tofg-gat", "lanegcn", "hivt", "mmtransformer",
                                                    "lanegcn-a2a-first"]
    assert record["split"] == "test" and record["table_i"] == (kind == "lane-change")
    assert all(r["samples"] == 3 and r["parameters"] > 0 and r["inference_ms_per_sample"] > 0 for r in record["rows"])
    assert (out / "compare.png").read_bytes()[:4] == b"\x89PNG"
    assert all((out / "runs" / r["model"] / "best.pt").is_file() for r in record["rows"])


def test_compare_names_an_unknown_model(shards, tmp_path) -> None:
    result = CliRunner().invoke(app, ["compare", "--shards", str(shards[1]), "--out", str(tmp_path / "r"),
                                      "--models", "tofg-gat,lanegnc"])
    assert result.exit_code == 2 and "unknown model(s) lanegnc" in result.output
