"""`tofg-data card`: every field of the card holds the manifest's (and the scenes') values; a card
without the scenes says what it cannot state; ingest keeps a synthetic world's record with its
logs; and a shard set served over loopback HTTP with its card trains exactly as the local copy."""

from __future__ import annotations

import json
import shutil

import polars as pl
import torch
from typer.testing import CliRunner

from tofg_cli.data import app
from tofg_data.dataset.card import CARD_NAME, dataset_card
from tofg_data.ingest.layout import read_marker
from tofg_data.shards.manifest import read_manifest
from tofg_data.synth.world_record import world_record_of
from tofg_model.training.train import TrainConfig, train
from tests.conftest import EXACT
from tests.shards.test_shard_set import Server

TINY = {"hidden": 16, "heads": 2, "embed_hidden": 16, "decoder_hidden": 16}


def front_matter(card: str) -> str:
    assert card.startswith("---\n")
    return card.split("---\n")[1]


def test_card_holds_every_field_with_the_manifests_values(built, exact_scenes, tmp_path):
    result = CliRunner().invoke(app, ["card", str(built), "--scenes", str(exact_scenes), "--out",
                                      str(tmp_path / "card.md")])
    assert result.exit_code == 0, result.output
    card = (tmp_path / "card.md").read_text()
    manifest = read_manifest(built)
    front = front_matter(card)
    for line in ('license: "apache-2.0"', 'size_categories:\n  - "n<1K"',
                 '  - "graph-ml"', '"synthetic"'):
        assert line in front, line
    for split in manifest.splits:
        assert f'- split: "{split}"\n        path: "{split}/*.tofg"' in front
    # provenance: synthetic, its generator and seed, the hours of the logs, the locations
    durations = pl.concat([pl.read_parquet(f) for f in (exact_scenes / "logs").rglob("*.parquet")])["duration_s"]
    assert "- data: synthetic (`tofg-data synth`)" in card
    assert f"- hours of driving: {durations.sum() / 3600:.2f} in {len(durations)} logs" in card
    assert "- locations: sg-one-north, us-nv-las-vegas-strip" in card
    assert (f"- generator: tofg-data synth {manifest.code_version}, seed {EXACT.seed}, {EXACT.logs} logs of "
            f"{EXACT.duration_s} s") in card
    for log, sha in manifest.sources["logs"].items():
        assert f"| {log} | `{sha}` |" in card
    for table, sha in manifest.sources["scenarios"].items():
        assert f"| scenario table {table} | `{sha}` |" in card
    # the config and its hash, counts and bytes per split, every shard's checksum, the versions
    assert f"Hash `{manifest.config_hash}`" in card and json.dumps(manifest.config, indent=1, sort_keys=True) in card
    for split in manifest.splits:
        entries = [e for e in manifest.shards if e.split == split]
        samples, size = sum(e.samples for e in entries), sum(e.bytes for e in entries)
        assert f"| {split} | {len(entries)} | {samples:,} | {size:,} | 0 | random {samples} |" in card
        assert f"| {split} | nodes |" in card and f"| {split} | edges |" in card
    for e in manifest.shards:
        assert f"| {e.file} | {e.split} | {e.samples:,} | {e.bytes:,} | `{e.sha256}` |" in card
    assert f"built by tofg {manifest.code_version}" in card and "shard format `tofg-shards` version 1" in card
    for section in ("## How to load", "## Licence", "## Intended use", "## Limitations"):
        assert section in card
    assert "ShardSet.open(\"shards\")" in card and "Synthetic: made by this project's generator" in card
    assert "license_name" not in front and "Apache-2.0" in card.split("## Licence")[1].split("##")[0]


def test_card_without_scenes_says_what_it_cannot_state_and_assumes_nuplans_terms(built):
    card = dataset_card(built)
    assert "hours of driving and whether the logs are real or synthetic are not stated here" in card
    assert "- locations (of the samples read): sg-one-north, us-nv-las-vegas-strip" in card
    assert 'license_name: "nuplan-terms-of-use"' in front_matter(card) and "nuPlan's terms of use apply" in card


def test_ingest_keeps_a_synthetic_worlds_record_with_each_log(exact_world, exact_scenes, tmp_path):
    record = read_marker(exact_scenes, exact_world.logs[0].stem)["synthetic"]
    assert record["generator"] == "tofg-data synth" and record["config"]["seed"] == EXACT.seed
    alone = tmp_path / "nuplan-v1.1" / "splits" / "mini" / exact_world.logs[0].name  # no synth.json above it
    alone.parent.mkdir(parents=True)
    shutil.copy(exact_world.logs[0], alone)
    assert world_record_of(alone) is None and world_record_of(exact_world.logs[0]) == record


def test_a_set_served_over_http_with_its_card_trains_as_the_local_copy(built, exact_scenes, tmp_path):
    local = tmp_path / "www" / "set"
    shutil.copytree(built, local)
    result = CliRunner().invoke(app, ["card", str(local), "--scenes", str(exact_scenes)])
    assert result.exit_code == 0, result.output
    assert (local / CARD_NAME).exists()
    server = Server(tmp_path / "www")
    config = TrainConfig(epochs=1, lr=1e-3, batch_size=4, workers=0, model_config=TINY)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train(local, tmp_path / "local", config, device="cpu")
        train(server.url, tmp_path / "remote", config, device="cpu", cache_dir=tmp_path / "cache")
    finally:
        torch.set_num_threads(threads)
        server.close()
    assert server.gets(CARD_NAME) == 0  # the card is for people: training never reads it
    weights = [torch.load(tmp_path / run / "best.pt", weights_only=True)["model"]["state"] for run in ("local", "remote")]
    assert weights[0].keys() == weights[1].keys() and all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    runs = [[{k: v for k, v in json.loads(line).items() if k not in ("seconds", "samples_per_s")}
             for line in (tmp_path / run / "metrics.jsonl").read_text().splitlines()] for run in ("local", "remote")]
    assert runs[0] == runs[1]
