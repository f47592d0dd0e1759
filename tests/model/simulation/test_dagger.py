"""``tofg-model dagger`` on the four cities: the new shard set holds the base set's shards unchanged
and one more shard per drive, in the split the drive was drawn from, verifies and reads back; the
relabelled samples are the states the planner reached (their ego is the simulated one, the target
the expert's way on), driven as simulate drives it (its plans rolled out when asked); a rerun
reuses every drive; a state that cannot be built is listed in the manifest's failures; bad inputs
are refused naming what is wrong, before anything is written."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from tofg_cli.data import app as data_app
from tofg_cli.model import app
from tests.model.attention.test_attention import save_run
from tests.model.data.test_dataset import FAST
from tofg_data.dataset.run import BuildConfig, build_shards
from tofg_data.mining.mine import write_scenarios
from tofg_data.shards.manifest import read_manifest
from tofg_data.shards.shard_set import ShardSet, sha256_file
from tofg_data.tofg.errors import SampleError
from tofg_data.tofg.factorised import materialiser
from tofg_data.tofg.sample import decode_provenance
from tofg_model.checkpoint import read_checkpoint
from tofg_model.simulation.config import SimulationConfig
from tofg_model.simulation.dagger import DAGGER_FOLDER, DaggerConfig, dagger, dagger_states
from tofg_model.simulation.maps import MapStore
from tofg_model.simulation.relabel import ExpertPath, relabelled_target
from tofg_model.simulation.rollout import observe, roll_out
from tofg_model.simulation.run import make_planner
from tofg_model.simulation.scenarios import draw_scenarios
from tofg_model.simulation.world import read_world

DRIVES = DaggerConfig(simulation=SimulationConfig(num=2, duration_s=8.0, seed=1))  # states at 1 s and 2 s


@pytest.fixture(scope="module")
def base(city_scenes, city_scenarios, tmp_path_factory) -> Path:
    """Fast-preset shards of six anchors, splits dealt in turn."""
    root = tmp_path_factory.mktemp("dagger_base")
    rows = pl.read_parquet(city_scenarios).sort("anchor_timestamp_us").head(6)
    write_scenarios(rows.with_columns(pl.Series("split", ["train", "val", "test"] * 2)), root / "dealt.parquet")
    build_shards(city_scenes, root / "dealt.parquet", root / "shards", BuildConfig(tofg=FAST))
    return root / "shards"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return save_run(tmp_path_factory.mktemp("dagger_run") / "best.pt", "tofg-gat")


@pytest.fixture(scope="module")
def aggregated(city_scenes, city_scenarios, base, checkpoint, tmp_path_factory):
    out = tmp_path_factory.mktemp("dagger_out") / "shards"
    return out, dagger(checkpoint, city_scenes, city_scenarios, base, out, split="test", config=DRIVES)


def test_the_states_are_sampled_while_the_experts_future_is_in_the_drive():
    assert dagger_states(DRIVES, 12, 0.5) == [10, 20]  # 80 steps, the 6 s future is 60 of them
    assert dagger_states(DaggerConfig(), 12, 0.5) == [10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120, 130, 140]
    with pytest.raises(ValueError, match="multiple of the replan interval"):
        DaggerConfig(every_s=0.75)


def test_the_new_set_is_the_base_and_one_shard_per_drive_in_its_split(aggregated, base, checkpoint):
    out, summary = aggregated
    old, new = read_manifest(base), read_manifest(out)
    assert new.shards[:len(old.shards)] == old.shards and new.config == old.config
    added = new.shards[len(old.shards):]
    folder = f"{DAGGER_FOLDER}/{sha256_file(checkpoint)[:12]}"  # the driving checkpoint's folder
    assert [s.file for s in added] == [f"{folder}/00000.tofg", f"{folder}/00001.tofg"]
    # drawn from the test split, they stay in it: no drive of a held-out log reaches training
    assert {s.split for s in added} == {"test"} and summary.scenarios == 2 and summary.failed == 0
    assert sum(s.samples for s in added) == summary.samples == 2 * 2 - summary.skipped
    for entry in new.shards:
        assert sha256_file(out / entry.file) == entry.sha256
    result = CliRunner().invoke(data_app, ["verify", str(out)])
    assert result.exit_code == 0, result.output


def test_the_relabelled_samples_are_the_states_the_planner_reached(aggregated, base):
    out, summary = aggregated
    with ShardSet.open(out) as shards:
        samples = [s for s in shards.samples("test", transform=materialiser(shards.manifest.config))
                   if decode_provenance(s["provenance"])["kind"] == "dagger"]
    assert len(samples) == summary.samples > 0
    for sample in samples:
        provenance = decode_provenance(sample["provenance"])
        assert provenance["dagger_step"] in (10, 20) and provenance["planner"] == "tofg-gat"
        assert np.isfinite(sample["target"]).all() and sample["target"].shape == (12, 3)
        assert len(sample["ego_nodes"]) > 0  # the TOFG was built, with the ego in it


def test_a_second_iteration_keeps_the_first_ones_drives_beside_its_own(aggregated, city_scenes, city_scenarios,
                                                                     checkpoint, tmp_path):
    first, _ = aggregated
    second = save_run(tmp_path / "second.pt", "lanegcn")  # another planner: another checkpoint
    out = tmp_path / "second"
    summary = dagger(second, city_scenes, city_scenarios, first, out, split="test", config=DRIVES)
    old, new = read_manifest(first), read_manifest(out)
    assert new.shards[:len(old.shards)] == old.shards and summary.scenarios == 2
    assert {s.file.rsplit("/", 1)[0] for s in new.shards[len(old.shards):]} == \
        {f"{DAGGER_FOLDER}/{sha256_file(second)[:12]}"}
    assert CliRunner().invoke(data_app, ["verify", str(out)]).exit_code == 0
    with pytest.raises(ValueError, match="already holds the drives of"):  # the same checkpoint's drives twice
        dagger(checkpoint, city_scenes, city_scenarios, first, tmp_path / "again", split="test", config=DRIVES)
    assert not (tmp_path / "again").exists()


def test_a_rerun_reuses_every_drive(aggregated, city_scenes, city_scenarios, base, checkpoint):
    out, first = aggregated
    before = (out / "manifest.json").read_bytes()
    again = dagger(checkpoint, city_scenes, city_scenarios, base, out, split="test", config=DRIVES)
    assert again.reused == 2 and again.samples == first.samples
    assert json.loads((out / "manifest.json").read_bytes())["shards"] == json.loads(before)["shards"]


def test_bad_inputs_are_refused_before_anything_is_written(city_scenes, city_scenarios, base, checkpoint, tmp_path):
    with pytest.raises(ValueError, match="a folder of its own"):
        dagger(checkpoint, city_scenes, city_scenarios, base, base / "inside", split="test", config=DRIVES)
    other = save_run(tmp_path / "other.pt", "tofg-gat", replace(FAST, segment_length_m=2.0))
    with pytest.raises(ValueError, match="another TOFG configuration"):
        dagger(other, city_scenes, city_scenarios, base, tmp_path / "x", split="test", config=DRIVES)
    with pytest.raises(ValueError, match="no scenarios in split 'train'"):
        dagger(checkpoint, city_scenes, city_scenarios, base, tmp_path / "y", split="train", config=DRIVES)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_the_command_summarises_and_refuses_bad_flags(city_scenes, city_scenarios, base, checkpoint, tmp_path):
    args = ["dagger", "--checkpoint", str(checkpoint), "--scenes", str(city_scenes), "--scenarios",
            str(city_scenarios), "--shards", str(base), "--split", "test", "--num", "1", "--duration-s", "7"]
    result = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert "1 drives (0 reused, 0 could not run): 1 relabelled samples" in result.output
    bad = CliRunner().invoke(app, [*args, "--every-s", "0.7", "--out", str(tmp_path / "bad")])
    assert bad.exit_code == 2 and "--every-s" in bad.output and "multiple of the replan interval" in bad.output
    for flag, value in (("--num", "0"), ("--duration-s", "6"), ("--max-offset-m", "0"), ("--workers", "0"),
                        ("--controller", "pid"), ("--plan-rollout", "spline")):
        bad = CliRunner().invoke(app, [*args, flag, value, "--out", str(tmp_path / "bad")])
        assert bad.exit_code == 2 and flag in bad.output
    assert not (tmp_path / "bad").exists()


def test_a_state_that_cannot_be_built_is_listed_not_dropped(city_scenes, city_scenarios, base, checkpoint, tmp_path,
                                                          monkeypatch):
    import tofg_model.simulation.dagger as module

    def refuse(*args, **kwargs):
        raise SampleError("made to fail")

    monkeypatch.setattr(module, "build_tofg", refuse)
    summary = dagger(checkpoint, city_scenes, city_scenarios, base, tmp_path / "out", split="test", config=DRIVES)
    reasons = sorted(f.reason for f in read_manifest(tmp_path / "out").failures if f.reason.startswith("dagger"))
    assert summary.samples == 0 and len(reasons) == 2 * 2 - summary.skipped > 0
    assert set(reasons) <= {f"dagger step {k}: SampleError: made to fail" for k in (10, 20)}
    assert read_manifest(tmp_path / "out").shards == read_manifest(base).shards  # no empty shard listed


def _dagger_targets(out: Path) -> np.ndarray:
    with ShardSet.open(out) as shards:
        return np.stack([s["target"] for s in shards.samples("test", transform=materialiser(shards.manifest.config))
                         if decode_provenance(s["provenance"])["kind"] == "dagger"])


def test_a_rolled_out_planner_is_driven_as_simulate_drives_it(aggregated, city_scenes, city_scenarios, base,
                                                              checkpoint, tmp_path):
    """With the bicycle roll-out the drives are simulate's drives of the rolled-out planner: every
    relabelled target is the one made from the state that drive reached, not the plain planner's."""
    config = replace(DRIVES, simulation=replace(DRIVES.simulation, plan_rollout="bicycle"))
    dagger(checkpoint, city_scenes, city_scenarios, base, tmp_path / "out", split="test", config=config)
    maps, tofg = MapStore(city_scenes, tmp_path / "static"), read_checkpoint(checkpoint).tofg_config
    expected = []
    for row in draw_scenarios(city_scenes, city_scenarios, "test", config.simulation, tofg):
        world = read_world(city_scenes, row, maps, tofg, config.simulation)
        ego = roll_out(world, make_planner(str(checkpoint), maps, config.simulation), config.simulation).ego
        t = world.log.frame_timestamp_us
        path = ExpertPath.of_log(world.log, int(t[world.frames[0]]), int(t[world.frames[-1]]))
        for k in dagger_states(config, tofg.future_steps, tofg.future_step_s):
            state = observe(world, k, ego.x, ego.y, ego.yaw)
            target = relabelled_target(path, int(state.log.frame_timestamp_us[state.frame]), *state.ego_pose,
                                       tofg.future_step_s, tofg.future_steps, config.relabel)
            if target is not None:
                expected.append(target)
    got, plain = _dagger_targets(tmp_path / "out"), _dagger_targets(aggregated[0])
    assert got.shape == np.shape(expected) and np.allclose(got, expected, atol=1e-3)
    assert got.shape != plain.shape or not np.allclose(got, plain, atol=1e-3)
