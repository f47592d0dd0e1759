"""The ego's attention (tofg_model/attention/weights.py, ``tofg-model attention``): TOFG-GAT's weights sum to 1
per head over all frames and equal a softmax recomputed here; LaneGCN's normalised message norms
sum to 1 over exactly the ego's pairs of each stage; ``top_nodes`` ranks by weight; the command
draws a PNG for TOFG-GAT and LaneGCN checkpoints, finds a sample by anchor token, and refuses a
model without attention. Real fast-preset samples of the ``exact_scenes`` world."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from tofg_cli.model import app
from tests.model.conftest import TINY_CONFIGS
from tests.model.data.test_dataset import FAST, write_shard_set
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.sample import FEATURE, decode_provenance
from tofg_model.attention.weights import NoAttention, ego_attention, lanegcn_attention, tofg_gat_attention, top_nodes
from tofg_model.checkpoint import save_checkpoint
from tofg_model.data import collate
from tofg_model.models import build_model

PNG = b"\x89PNG\r\n\x1a\n"


def tiny(name: str, seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return build_model(name, TINY_CONFIGS[name]).eval()


def test_tofg_gat_weights_sum_to_one_per_head_and_equal_a_direct_softmax(samples):
    model = tiny("tofg-gat")
    batch = collate(samples[:3])
    found = tofg_gat_attention(model, batch)
    frames = batch.agent_valid.shape[1]
    assert len(found) == 3
    for attention, sample in zip(found, samples[:3]):
        assert attention.weights.shape == (len(sample["node_features"]), 2)
        assert (attention.weights >= 0).all()
        np.testing.assert_allclose(attention.weights.sum(0), 1.0, atol=1e-5)
    # sample 1: its nodes start after sample 0's, so a wrong offset shows
    with torch.no_grad():
        h = model.encode(batch)
        query, keyed = model.attention_inputs(h, model.ego_embedding(h, batch))
        query, nodes = query[1], keyed[batch.batch == 1]
        q = model.attention.q(query).view(2, -1)
        k = model.attention.k(nodes).view(len(nodes), 2, -1)
        direct = torch.softmax((k * q).sum(-1) / math.sqrt(q.shape[1]), dim=0).double().numpy()
    n = len(nodes) // frames
    current = found[1].last_frame()
    np.testing.assert_array_equal(current.rows, np.arange((frames - 1) * n, frames * n))
    np.testing.assert_allclose(current.weights, direct[(frames - 1) * n:], rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(current.mass, direct[(frames - 1) * n:].sum(0), rtol=1e-5)
    assert (current.mass < 1 - 1e-3).all()  # the older frames hold some of the weight


@pytest.mark.parametrize("name", ["lanegcn", "lanegcn-a2a-first"])
def test_lanegcn_weights_sum_to_one_over_exactly_the_egos_pairs(samples, name):
    model = tiny(name)
    batch = collate(samples[:3])
    found = lanegcn_attention(model, batch)
    assert [list(f) for f in found] == [list(model.config.fusion_order)] * 3
    _, agent_pos = model.actor_inputs(batch)
    radius = {"a2l": model.config.a2l_radius_m, "l2a": model.config.l2a_radius_m, "a2a": model.config.a2a_radius_m}
    agent_start = 0
    for s, (stages, sample) in enumerate(zip(found, samples[:3])):
        ego = agent_pos[agent_start].double().numpy()
        agents = agent_pos[agent_start:agent_start + len(sample["agent_history"])].double().numpy()
        lanes = sample["lane_features"][:, :2].astype(np.float64)
        for stage, attention in stages.items():
            rows = agents if stage == "a2a" else lanes
            near = np.flatnonzero(((rows - ego) ** 2).sum(1) <= radius[stage] ** 2)
            np.testing.assert_array_equal(np.sort(attention.rows), near, err_msg=f"sample {s} {stage}")
            assert attention.weights.shape == (len(near), 1) and (attention.weights >= 0).all()
            if len(near):
                np.testing.assert_allclose(attention.weights.sum(), 1.0, rtol=1e-12)
        assert 0 in stages["a2a"].rows  # the ego's pair with itself is one of its A2A pairs
        agent_start += len(sample["agent_history"])
    assert any(len(stages[stage].rows) > 1 for stages in found for stage in ("a2l", "l2a"))


def test_top_nodes_are_the_k_heaviest_most_first_and_describe_the_node(samples):
    attention = tofg_gat_attention(tiny("tofg-gat"), collate(samples[:1]))[0]
    rows = top_nodes(attention, samples[0], 5)
    assert [r.rank for r in rows] == [1, 2, 3, 4, 5]
    weights = [r.weight for r in rows]
    assert weights == sorted(weights, reverse=True)
    np.testing.assert_allclose(weights, np.sort(attention.mean)[::-1][:5])
    frames = samples[0]["agent_history"].shape[1]
    n = len(samples[0]["node_features"]) // frames
    for r in rows:
        x = samples[0]["node_features"][r.index]
        assert r.frame == r.index // n and (r.x, r.y) == (float(x[FEATURE["mid_x"]]), float(x[FEATURE["mid_y"]]))
        assert r.occupant == ("none" if not x[FEATURE["occupied"]] else "ego" if x[FEATURE["occupant_is_ego"]]
                              else "agent")
        np.testing.assert_allclose(np.mean(r.head_weights), r.weight)
    assert len(top_nodes(attention, samples[0], 10 ** 6)) == len(attention.rows)
    with pytest.raises(ValueError, match="--top must be >= 1"):
        top_nodes(attention, samples[0], 0)
    with pytest.raises(NoAttention, match="supported: tofg-gat, lanegcn, lanegcn-a2a-first"):
        ego_attention("hivt", tiny("hivt"), collate(samples[:1]))


def save_run(path: Path, name: str, tofg: TofgConfig = FAST) -> Path:
    """A checkpoint as training writes it, of a tiny ``name`` after one optimizer step, trained on
    shards of ``tofg`` (the fast preset)."""
    model = tiny(name)
    optimizer = torch.optim.Adam(model.parameters())
    sum(p.sum() for p in model.parameters()).backward()
    optimizer.step()
    save_checkpoint(path, {
        "model": {"name": name, "config": model.config.to_dict(), "state": model.state_dict()},
        "optimizer": optimizer.state_dict(), "train_config": {"batch_size": 3, "heading_weight": 1.0},
        "data": {"location": "shards", "config_hash": "0" * 64, "tofg": tofg.to_dict()},
        "progress": {"epoch": 1, "batches_done": 0, "world_size": 1, "train_loss_sum": 0.0, "train_samples": 0,
                     "seconds": 0.0},
        "best": {"val_loss": float("inf"), "epoch": 0}})
    return path


@pytest.fixture(scope="module")
def shard_root(samples, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("attention") / "shards"
    write_shard_set(root, {"test": [2, 1]}, lambda i: samples[i])
    return root


def test_cli_draws_tofg_gat_attention_and_lists_the_top_nodes(shard_root, samples, tmp_path):
    out = tmp_path / "att.png"
    result = CliRunner().invoke(app, ["attention", "--checkpoint", str(save_run(tmp_path / "gat.pt", "tofg-gat")),
                                      "--shards", str(shard_root), "--sample", "1", "--out", str(out), "--top", "4"])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == PNG
    assert "tofg-gat on test sample 1" in result.output and "the 4 most attended node rows" in result.output
    assert "head 2" in result.output and "share of the weight on the current frame's nodes" in result.output


@pytest.mark.parametrize("name", ["lanegcn", "lanegcn-a2a-first"])
def test_cli_draws_lanegcn_attention_of_the_sample_an_anchor_token_names(shard_root, samples, tmp_path, name):
    token = decode_provenance(samples[2]["provenance"])["anchor_token"]
    out = tmp_path / "att.png"
    result = CliRunner().invoke(app, ["attention", "--checkpoint", str(save_run(tmp_path / "lanegcn.pt", name)),
                                      "--shards", str(shard_root), "--sample", token, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == PNG
    assert f"{name} on test sample 2" in result.output
    assert all(f"{stage}: the " in result.output for stage in ("a2l", "l2a", "a2a"))


def test_cli_refuses_a_model_without_attention_and_an_unknown_sample(shard_root, tmp_path):
    runner = CliRunner()
    hivt = runner.invoke(app, ["attention", "--checkpoint", str(save_run(tmp_path / "hivt.pt", "hivt")),
                               "--shards", str(shard_root), "--sample", "0", "--out", str(tmp_path / "a.png")])
    assert hivt.exit_code == 2 and not (tmp_path / "a.png").exists()
    assert "model 'hivt' has no attention map here; supported: tofg-gat, lanegcn, lanegcn-a2a-first" in hivt.output
    missing = runner.invoke(app, ["attention", "--checkpoint", str(save_run(tmp_path / "gat.pt", "tofg-gat")),
                                  "--shards", str(shard_root), "--sample", "ffff", "--out", str(tmp_path / "a.png")])
    assert missing.exit_code == 2 and "no sample 'ffff' in split 'test'" in missing.output


def test_the_picture_colours_by_rank_so_the_bulk_of_the_nodes_is_not_dark():
    from tofg_model.attention.picture import PERCENTILES, colour_scale, top_rows

    # a softmax over 5,000 nodes: weights spanning ten decades, most far below the heaviest
    logits = np.random.default_rng(0).normal(0.0, 4.0, 5000)
    weights = np.exp(logits - logits.max())
    weights /= weights.sum()
    norm, percent = colour_scale([weights[:2500], weights[2500:]])
    assert list(percent) == list(PERCENTILES)
    colour = np.asarray(norm(weights)) / (norm.Ncmap - 1)  # 0 the lowest colour, 1 the highest
    # on a linear scale the median node sits at ~0 of the range; by rank, three quarters of the nodes
    # are above the lowest colour, and each band holds its share of them
    assert weights.max() / np.median(weights) > 1e4 and np.median(weights) / weights.max() < 1e-4
    assert (colour > 0).mean() > 0.74 and 0.1 < np.median(colour) < 0.5
    bands = np.bincount(np.searchsorted(norm.boundaries, weights, side="right").clip(1, len(PERCENTILES) - 1) - 1)
    np.testing.assert_allclose(bands / len(weights), np.diff(PERCENTILES) / 100, atol=2e-3)
    assert list(top_rows(np.array([0.1, 0.5, 0.1, 0.3]), 3)) == [1, 3, 0]
    uniform, _ = colour_scale([np.full(10, 0.1)])  # one value: one band, no error
    assert len(uniform.boundaries) == 2
