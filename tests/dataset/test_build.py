"""`tofg-data build`, `verify`, `inspect` on an ingested synthetic world: determinism across workers
and executors, resume after SIGKILL, failures listed, both storage forms read back the same."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import polars as pl
from typer.testing import CliRunner

from tofg_cli.data import app
from tofg_data.dataset.run import BuildConfig, build_shards
from tofg_data.dataset.shard_job import BUILD_STATE
from tofg_data.mining.mine import write_scenarios
from tofg_data.shards.manifest import read_manifest
from tofg_data.shards.shard_set import ShardSet
from tofg_data.tofg.factorised import materialise
from tofg_data.tofg.sample import TENSORS, decode_provenance
from tests.dataset.conftest import FAST, SHARD_MB


def shard_files(root: Path) -> dict[str, bytes]:
    """Every file of a shard set except the build's own state."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and BUILD_STATE not in p.relative_to(root).parts}


def test_build_writes_every_scenario_once_in_plan_order(built, scenarios, tmp_path) -> None:
    manifest = read_manifest(built)
    table = pl.read_parquet(scenarios)
    assert sum(s.samples for s in manifest.shards) == len(table) and not manifest.failures
    assert len(manifest.shards) > 4 and manifest.splits == ("test", "train", "val")
    with ShardSet.open(built, cache_dir=tmp_path / "cache") as shard_set:
        for split in ("train", "val", "test"):
            tokens = [decode_provenance(s["provenance"])["anchor_token"] for s in shard_set.samples(split)]
            expected = table.filter(pl.col("split") == split).sort(["log", "anchor_timestamp_us"])["anchor_token"]
            assert tokens == expected.to_list()
        sample = materialise(shard_set.get("train", 0))
    assert list(sample) == list(TENSORS)
    assert manifest.config["tofg"] == FAST.to_dict() and manifest.config["storage"] == "factorised"
    assert set(manifest.sources["logs"]) == set(table["log"].to_list())


def test_two_workers_give_the_same_bytes(built, exact_scenes, scenarios, tmp_path) -> None:
    out = tmp_path / "two"
    build_shards(exact_scenes, scenarios, out, BuildConfig(tofg=FAST, shard_size_mb=SHARD_MB, workers=2))
    assert shard_files(out) == shard_files(built)


def test_ray_gives_the_same_bytes(built, exact_scenes, scenarios, tmp_path) -> None:
    out = tmp_path / "ray"
    build_shards(exact_scenes, scenarios, out, BuildConfig(tofg=FAST, shard_size_mb=SHARD_MB, workers=2,
                                                           executor="ray"))
    assert shard_files(out) == shard_files(built)


def test_materialised_storage_reads_back_the_same_tensors(built, exact_scenes, scenarios, tmp_path) -> None:
    out = tmp_path / "materialised"
    build_shards(exact_scenes, scenarios, out, BuildConfig(tofg=FAST, shard_size_mb=SHARD_MB, storage="materialised"))
    with ShardSet.open(built, cache_dir=tmp_path / "a") as a, ShardSet.open(out, cache_dir=tmp_path / "b") as b:
        first = list(a.samples("val"))
        second = list(b.samples("val"))
        assert len(first) == len(second) > 0
        for x, y in zip(first, second):
            x, y = materialise(x), materialise(y)
            assert list(x) == list(y)
            for name in x:
                assert x[name].dtype == y[name].dtype and np.array_equal(x[name], y[name]), name
        assert sum(s.bytes for s in b.manifest.shards) > sum(s.bytes for s in a.manifest.shards)


def test_a_killed_build_resumes_to_the_same_bytes(exact_scenes, scenarios, tmp_path) -> None:
    one_per_shard = 1e-4  # a shard per sample: many shards, so the kill lands mid-build
    config = BuildConfig(tofg=FAST, shard_size_mb=one_per_shard)
    whole = tmp_path / "whole"
    build_shards(exact_scenes, scenarios, whole, config)
    out = tmp_path / "killed"
    code = (f"from pathlib import Path\nfrom tofg_data.dataset.run import BuildConfig, build_shards\n"
            f"from tofg_data.tofg.config import preset\n"
            f"build_shards(Path({str(exact_scenes)!r}), Path({str(scenarios)!r}), Path({str(out)!r}), "
            f"BuildConfig(tofg=preset('fast'), shard_size_mb={one_per_shard}))\n")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[2])
    records = out / BUILD_STATE
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(records.rglob("*.done.json"))) < 3:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = {p: p.stat().st_mtime_ns for p in out.rglob("shard-*.tofg")
                   if (records / p.relative_to(out)).with_name(p.name + ".done.json").exists()}
    assert len(done_before) >= 3 and not (out / "manifest.json").exists()

    summary = build_shards(exact_scenes, scenarios, out, config)
    assert shard_files(out) == shard_files(whole)
    assert all(p.stat().st_mtime_ns == t for p, t in done_before.items()), "finished shards were rebuilt"
    assert sum(r.skipped for r in summary.shards) >= len(done_before)


def test_samples_that_cannot_be_built_are_listed(exact_scenes, scenarios, tmp_path) -> None:
    table = pl.read_parquet(scenarios)
    bad = table.head(2).with_columns(pl.Series("anchor_token", ["00000000deadbeef", table["anchor_token"][1]]),
                                     pl.Series("log", [table["log"][0], "no-such-log"]))
    path = tmp_path / "bad.parquet"
    write_scenarios(pl.concat([bad, table.tail(3)]), path)
    result = CliRunner().invoke(app, ["build", str(exact_scenes), str(path), "--out", str(tmp_path / "out"),
                                      "--preset", "fast"])
    assert result.exit_code == 1, result.output
    manifest = read_manifest(tmp_path / "out")
    assert sum(s.samples for s in manifest.shards) == 3
    reasons = {f.anchor_token: f.reason for f in manifest.failures}
    assert "no lidar frame with token 00000000deadbeef" in reasons["00000000deadbeef"]
    assert "no-such-log" in reasons[table["anchor_token"][1]]
    assert "not built" in result.output


def test_build_refuses_a_table_without_splits(exact_scenes, scenarios, tmp_path) -> None:
    path = tmp_path / "nosplit.parquet"
    write_scenarios(pl.read_parquet(scenarios).drop("split"), path)
    result = CliRunner().invoke(app, ["build", str(exact_scenes), str(path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "lacks column(s) split" in result.output and "tofg-data split" in result.output


def test_verify_and_inspect_from_the_command_line(built, tmp_path) -> None:
    ok = CliRunner().invoke(app, ["verify", str(built)])
    assert ok.exit_code == 0 and "ok" in ok.output
    report = CliRunner().invoke(app, ["inspect", str(built)])
    assert report.exit_code == 0 and "random" in report.output and "succ_1" in report.output

    copy = tmp_path / "copy"
    for name, data in shard_files(built).items():
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        (copy / name).write_bytes(data)
    victim = sorted(copy.glob("val/shard-*.tofg"))[0]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    bad = CliRunner().invoke(app, ["verify", str(copy)])
    assert bad.exit_code == 1 and victim.name in bad.output and "sha256" in bad.output
    assert json.loads((copy / "manifest.json").read_text())["format_version"] == 1


def test_nan_in_the_scenes_fails_those_samples_not_the_build(exact_scenes, scenarios, tmp_path) -> None:
    """Issue 25 case 9: NaN in one log's ego states made the whole build exit 2 with "tensor
    'target' holds NaN or infinity", naming nothing; now that log's samples are listed in the
    manifest, named and with the reason, the other log's are built, and the exit code is 1."""
    scenes = tmp_path / "scenes"
    shutil.copytree(exact_scenes, scenes)
    table = pl.read_parquet(scenarios)
    poisoned = sorted(set(table["log"]))[0]
    frames = next(scenes.glob(f"frames/location=*/log={poisoned}/part-0.parquet"))
    pl.read_parquet(frames).with_columns(pl.lit(float("nan")).alias("x")).write_parquet(frames)
    result = CliRunner().invoke(app, ["build", str(scenes), str(scenarios), "--out", str(tmp_path / "out"),
                                      "--preset", "fast", "--splits", "train"])
    assert result.exit_code == 1, result.output
    manifest = read_manifest(tmp_path / "out")
    train = table.filter(pl.col("split") == "train")
    assert {f.log for f in manifest.failures} == {poisoned}
    assert len(manifest.failures) == (train["log"] == poisoned).sum()
    assert all("NaN or infinity" in f.reason for f in manifest.failures), manifest.failures
    assert sum(s.samples for s in manifest.shards) == (train["log"] != poisoned).sum()
    assert f"not built {poisoned} @ {manifest.failures[0].anchor_token}: " in " ".join(result.output.split())
