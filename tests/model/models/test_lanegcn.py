"""LaneGCN baseline: output shapes on real and hand-made samples, the multi-scale lane relations and
the radius pairs exactly, the ActorNet inputs, gradients to every parameter, no leakage across the
samples of a batch, invariance to the order of agents and lanes, parameter counts, configs and the
two registry names (overfitting: test_learning.py). Real samples: fast-preset samples of the
``exact_scenes`` world; tiny widths keep it quick."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from tofg_data.tofg.sample import EdgeType
from tofg_model.data.batch import TofgBatch, collate
from tofg_model.loss import imitation_loss
from tofg_model.models.lanegcn import (
    A2A_FIRST, A2A_FIRST_NAME, BUILDERS, NAME, AttentionStage, LaneConv, LaneConvStack, LaneGcn, LaneGcnConfig, compose,
    lane_relations, parameter_breakdown, radius_pairs)
from tests.model.conftest import randomise_zeroed_heads

TINY = {"hidden": 16, "actor_channels": [8, 16], "actor_blocks": 1, "map_blocks": 1, "attention_layers": 1}
ORDERS = {NAME: ("a2l", "l2a", "a2a"), A2A_FIRST_NAME: ("a2a", "a2l", "l2a")}
FLOATS = ("agent_history", "lane_features", "target")


def tiny_model(name: str = NAME, seed: int = 0, dtype: torch.dtype = torch.float64, **overrides: object) -> LaneGcn:
    torch.manual_seed(seed)
    return randomise_zeroed_heads(BUILDERS[name]({**TINY, **overrides})).to(dtype)


def as_dtype(batch: TofgBatch, dtype: torch.dtype = torch.float64) -> TofgBatch:
    return replace(batch, **{name: getattr(batch, name).to(dtype) for name in FLOATS})


# the hand-made lane graph: a chain 0 -> 1 -> 2 -> 3 forking to 4 and 5, which merge again into 6;
# lane 7 -> 8 runs beside 0 -> 1 on its left
SUCC = [(0, 1), (1, 2), (2, 3), (3, 4), (3, 5), (4, 6), (5, 6), (7, 8)]
LEFT = [(0, 7), (1, 8)]
RIGHT = [(7, 0), (8, 1)]
LANE_XY = [(0, 0), (2, 0), (4, 0), (6, 0), (8, 1), (8, -1), (10, 0), (0, 3.5), (2, 3.5)]


def hand_sample(agents: int = 3, lanes: bool = True, shift: float = 0.0) -> dict[str, np.ndarray]:
    """A sample made by hand: the ego driving along x at 5 m/s, ``agents - 1`` others (the second
    one unobserved in its first two history steps), and the lane graph above (or none). ``shift``
    moves the other agents along x."""
    times = np.linspace(-1.5, 0.0, 5)
    history = np.zeros((agents, 5, 7), np.float32)
    history[0, :, 0], history[0, :, 3], history[0, :, 5:] = 5.0 * times, 5.0, (4.6, 1.9)
    for a in range(1, agents):
        yaw = 0.3 * a
        history[a, :, 0] = 3.0 * a + shift + 4.0 * math.cos(yaw) * times
        history[a, :, 1] = -2.0 * a + 4.0 * math.sin(yaw) * times
        history[a, :, 2:] = (yaw, 4.0 * math.cos(yaw), 4.0 * math.sin(yaw), 4.5, 2.0)
    valid = np.ones((agents, 5), bool)
    if agents > 2:
        valid[2, :2] = False
        history[2, :2] = 0.0
    target = np.stack([2.5 * np.arange(1, 13), 0.1 * np.arange(12), 0.01 * np.arange(12)], 1).astype(np.float32)
    if lanes:
        xy = np.array(LANE_XY, np.float32)
        features = np.zeros((len(xy), 10), np.float32)
        features[:, :2], features[:, 2] = xy, 2.0
        features[:, 7] = 1.0  # tl_none
        features[:7, 8] = 1.0  # on route
        features[4:6, 9] = 1.0  # the fork is a connector
        edges = [(s, d, EdgeType.SUCC_1) for s, d in SUCC] + [(d, s, EdgeType.PRED_1) for s, d in SUCC]
        edges += [(s, d, EdgeType.LEFT) for s, d in LEFT] + [(s, d, EdgeType.RIGHT) for s, d in RIGHT]
        lane_edges = np.array([e[:2] for e in edges], np.int32).T
        lane_types = np.array([e[2] for e in edges], np.uint8)
        lane_ids = np.array([1, 1, 1, 1, 2, 3, 4, 5, 5], np.int64)
    else:
        features, lane_edges = np.zeros((0, 10), np.float32), np.zeros((2, 0), np.int32)
        lane_types, lane_ids = np.zeros(0, np.uint8), np.zeros(0, np.int64)
    return {"node_features": np.zeros((1, 16), np.float32), "edge_index": np.zeros((2, 0), np.int32),
            "edge_type": np.zeros(0, np.uint8), "ego_nodes": np.zeros(0, np.int32), "target": target,
            "agent_history": history, "agent_valid": valid, "lane_features": features,
            "lane_edge_index": lane_edges, "lane_edge_type": lane_types, "lane_ids": lane_ids}


def relation(pairs: torch.Tensor, r: int) -> list[tuple[int, int]]:
    rows = pairs[:, pairs[2] == r]
    return list(zip(rows[0].tolist(), rows[1].tolist()))


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_output_shape_and_ranges_on_real_samples(samples, name):
    batch = collate(samples[:3])
    model = tiny_model(name, dtype=torch.float32)
    pred = model(batch)
    assert pred.shape == (3, 12, 3) and pred.dtype == torch.float32
    assert torch.isfinite(pred).all()
    assert (pred[..., 2] >= -math.pi).all() and (pred[..., 2] < math.pi).all()


def test_output_shape_on_hand_made_samples():
    """An ego alone without lanes, a full scene, and a batch with no lanes at all."""
    model = tiny_model(dtype=torch.float32)
    pred = model(collate([hand_sample(1, lanes=False), hand_sample(3)]))
    assert pred.shape == (2, 12, 3) and torch.isfinite(pred).all()
    alone = model(collate([hand_sample(1, lanes=False)]))
    assert alone.shape == (1, 12, 3) and torch.isfinite(alone).all()
    no_lanes = model(collate([hand_sample(2, lanes=False), hand_sample(3, lanes=False)]))
    assert no_lanes.shape == (2, 12, 3) and torch.isfinite(no_lanes).all()


def test_lane_relations_follow_every_branch_and_merge_once():
    batch = collate([hand_sample()])
    pairs = lane_relations(batch.lane_edge_index, batch.lane_edge_type, 9, (1, 2, 4))
    succ2 = [(0, 2), (1, 3), (2, 4), (2, 5), (3, 6)]  # (3, 6) through 4 and through 5: once
    succ4 = [(0, 4), (0, 5), (1, 6)]
    assert relation(pairs, 0) == sorted(SUCC)
    assert relation(pairs, 1) == succ2
    assert relation(pairs, 2) == succ4
    assert relation(pairs, 3) == [(d, s) for s, d in sorted(SUCC)]
    assert relation(pairs, 4) == [(d, s) for s, d in succ2]
    assert relation(pairs, 5) == [(d, s) for s, d in succ4]
    assert relation(pairs, 6) == LEFT and relation(pairs, 7) == RIGHT
    assert pairs.shape == (3, 2 * (8 + 5 + 3) + 4)
    consecutive = lane_relations(batch.lane_edge_index, batch.lane_edge_type, 9, (1, 2, 3, 4))
    assert relation(consecutive, 2) == [(0, 3), (1, 4), (1, 5), (2, 6)]
    assert relation(consecutive, 3) == succ4
    # a second sample's pairs are the first's shifted by its row offset
    two = collate([hand_sample(), hand_sample()])
    both = lane_relations(two.lane_edge_index, two.lane_edge_type, 18, (1, 2, 4))
    assert relation(both, 2) == succ4 + [(u + 9, v + 9) for u, v in succ4]


def test_real_pred_edges_are_the_succ_edges_reversed(samples):
    """Why ``lane_relations`` reads only SUCC_1: the data's PRED_1 edges add nothing."""
    for sample in samples:
        edges, types = sample["lane_edge_index"].astype(np.int64), sample["lane_edge_type"]
        succ = {tuple(e) for e in edges[:, types == EdgeType.SUCC_1].T}
        pred = {tuple(e) for e in edges[:, types == EdgeType.PRED_1].T}
        assert succ and pred == {(d, s) for s, d in succ}
        assert set(types.tolist()) <= {EdgeType.SUCC_1, EdgeType.PRED_1, EdgeType.LEFT, EdgeType.RIGHT}


def test_compose_joins_on_the_middle_row():
    first = torch.tensor([[0, 0, 2], [1, 2, 1]])
    second = torch.tensor([[2, 1, 1, 3], [0, 3, 2, 0]])
    assert compose(first, second, 4).tolist() == [[0, 0, 0, 2, 2], [0, 2, 3, 2, 3]]
    assert compose(first, torch.zeros((2, 0), dtype=torch.int64), 4).shape == (2, 0)


def test_radius_pairs_are_within_a_sample_and_include_the_radius():
    targets = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 0.0]])
    contexts = torch.tensor([[3.0, 4.0], [20.0, 0.0], [0.0, 5.0], [0.0, 5.001]])
    pairs = radius_pairs(targets, torch.tensor([0, 0, 1]), contexts, torch.tensor([0, 0, 1, 1]), 2, 5.0)
    # target 2 is 5 m from context 0 too, but in another sample
    assert pairs.tolist() == [[0, 2], [0, 2]]
    wide = radius_pairs(targets, torch.tensor([0, 0, 1]), contexts, torch.tensor([0, 0, 1, 1]), 2, 10.0)
    assert wide.tolist() == [[0, 1, 1, 2, 2], [0, 0, 1, 2, 3]]
    empty = radius_pairs(targets, torch.tensor([0, 0, 1]), contexts[:0], torch.zeros(0, dtype=torch.int64), 2, 5.0)
    assert empty.shape == (2, 0)


def test_actor_inputs_zero_unobserved_steps_and_use_the_last_observed_position():
    sample = hand_sample(3)
    sample["agent_valid"][1, 4] = False  # agent 1 unobserved at t0
    batch = collate([sample])
    inputs, position = tiny_model(dtype=torch.float32).actor_inputs(batch)
    history = batch.agent_history
    assert inputs.shape == (3, 9, 5)
    assert torch.equal(inputs[2, :, :2], torch.zeros(9, 2)) and torch.equal(inputs[1, :, 4], torch.zeros(9))
    # displacements: 0 at the first step and at the first observed step after a gap
    assert torch.equal(inputs[:, :2, 0], torch.zeros(3, 2)) and torch.equal(inputs[2, :2, 2], torch.zeros(2))
    torch.testing.assert_close(inputs[0, 0, 1:], torch.full((4,), 5.0 * 0.375 / 10.0))
    torch.testing.assert_close(inputs[0, 2:4, 3], torch.tensor([1.0, 0.0]))  # cos, sin of yaw 0
    torch.testing.assert_close(inputs[1, 4:8, 0], torch.tensor([0.4 * math.cos(0.3), 0.4 * math.sin(0.3), 0.45, 0.2]))
    assert torch.equal(inputs[:, 8], batch.agent_valid.float())
    assert torch.equal(position, torch.stack([history[0, 4, :2], history[1, 3, :2], history[2, 4, :2]]))


@pytest.mark.parametrize("order", [("a2l", "l2l", "l2a", "a2a"), ORDERS[A2A_FIRST_NAME]])
def test_every_parameter_receives_a_gradient(samples, order):
    """Real samples (agents and lanes near each other, left / right and 4-hop lane pairs) and a
    hand-made one; LaneGCN's lane-to-lane stage included in the first order."""
    batch = as_dtype(collate([samples[0], hand_sample(), samples[2]]))
    model = tiny_model(fusion_order=order, lane_scales=[1, 2, 4])
    imitation_loss(model(batch), batch.target).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    # each lane convolution holds its self and 8 relation weights in one matrix: every block is used
    for name, module in model.named_modules():
        if isinstance(module, LaneConv):
            blocks = module.weights.weight.grad.view(9, 16, 16).abs().sum((1, 2))
            assert (blocks > 0).all(), (name, blocks)


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_a_batch_of_two_equals_each_sample_alone(samples, name):
    model = tiny_model(name).eval()
    with torch.no_grad():
        together = model(as_dtype(collate(samples[:2])))
        apart = torch.cat([model(as_dtype(collate([s]))) for s in samples[:2]])
    torch.testing.assert_close(together, apart, rtol=0, atol=1e-10)


def test_the_order_of_other_agents_and_of_lanes_does_not_matter(samples):
    sample = samples[0]
    rng = np.random.default_rng(5)
    agents = np.concatenate([[0], 1 + rng.permutation(len(sample["agent_history"]) - 1)])
    lanes = rng.permutation(len(sample["lane_features"]))
    new_index = np.empty_like(lanes)
    new_index[lanes] = np.arange(len(lanes))
    shuffled = dict(sample, agent_history=sample["agent_history"][agents], agent_valid=sample["agent_valid"][agents],
                    lane_features=sample["lane_features"][lanes], lane_ids=sample["lane_ids"][lanes],
                    lane_edge_index=new_index[sample["lane_edge_index"]].astype(np.int32))
    model = tiny_model(fusion_order=["a2l", "l2l", "l2a", "a2a"]).eval()
    with torch.no_grad():
        torch.testing.assert_close(model(as_dtype(collate([shuffled]))), model(as_dtype(collate([sample]))),
                                   rtol=0, atol=1e-9)


def test_other_agents_reach_the_ego_only_within_the_radii():
    """Other agents within a2a_radius_m change the prediction; beyond every radius they do not."""
    model = tiny_model(a2a_radius_m=30.0).eval()
    with torch.no_grad():
        base = model(as_dtype(collate([hand_sample(3)])))
        moved = model(as_dtype(collate([hand_sample(3, shift=1.0)])))
        far = model(as_dtype(collate([hand_sample(3, shift=1000.0)])))
        alone = model(as_dtype(collate([hand_sample(1)])))
    assert not torch.allclose(base, moved)
    torch.testing.assert_close(far, alone, rtol=0, atol=1e-12)


def res1d(n_in: int, n_out: int) -> int:
    return 3 * n_in * n_out + 3 * n_out * n_out + 4 * n_out + (n_in * n_out + 2 * n_out if n_in != n_out else 0)


def test_parameter_counts_of_both_orders_near_the_papers_1_9m():
    """The arithmetic of tofg_model/models/lanegcn.md."""
    d = 128
    linear_norm = d * d + 2 * d
    actor = (res1d(9, 32) + res1d(32, 32) + res1d(32, 64) + res1d(64, 64) + res1d(64, 128) + res1d(128, 128)
             + sum(3 * c * d + 2 * d for c in (32, 64, 128)) + res1d(128, 128))
    lane_conv = 9 * d * d + 2 * d + linear_norm  # self + succ / pred at 3 scales + left + right
    map_net = 2 * (2 * d + d + linear_norm) + 4 * lane_conv
    attention = (2 * d + d + linear_norm) + linear_norm + (3 * d * d + 2 * d + d * d) + d * d + 2 * d + linear_norm
    a2l = (d + 6) * d + 2 * d + 2 * attention
    head = 2 * linear_norm + d * 36 + 36
    expected = {"actor_net": actor, "map_net": map_net, "0:a2l": a2l, "1:l2a": 2 * attention,
                "2:a2a": 2 * attention, "head": head, "total": 1_966_692}
    counts = parameter_breakdown(BUILDERS[NAME](None))
    print(f"\nLaneGCN default parameters: {counts}")
    assert counts == expected
    assert actor == 423_488 and map_net == 691_456 and attention == 132_736
    assert abs(counts["total"] - 1_900_000) <= 0.1 * 1_900_000
    a2a_first = parameter_breakdown(BUILDERS[A2A_FIRST_NAME](None))
    assert a2a_first["total"] == counts["total"] and list(a2a_first)[2:5] == ["0:a2a", "1:a2l", "2:l2a"]
    # the original LaneGCN layout (6 scales, a lane-to-lane stage): docs/MODELS.md §2.5's single-mode 3,409,508
    # plus the six extra actor input channels (768) and the two extra lane meta columns (256)
    original = LaneGcn(LaneGcnConfig(lane_scales=(1, 2, 4, 8, 16, 32), fusion_order=("a2l", "l2l", "l2a", "a2a")))
    assert parameter_breakdown(original)["total"] == 3_409_508 + 768 + 256


def test_configs_and_the_two_registry_names():
    assert BUILDERS[NAME](None).config == LaneGcnConfig()
    assert BUILDERS[A2A_FIRST_NAME](None).config == A2A_FIRST
    assert A2A_FIRST.fusion_order == ("a2a", "a2l", "l2a") and LaneGcnConfig().fusion_order == ORDERS[NAME]
    model = BUILDERS[A2A_FIRST_NAME](TINY)
    assert model.config.fusion_order == ORDERS[A2A_FIRST_NAME] and model.config.actor_channels == (8, 16)
    assert [type(m) for m in model.fusion] == [AttentionStage] * 3 and model.fusion[1].meta is not None
    with_l2l = BUILDERS[NAME]({"fusion_order": ["a2l", "l2l", "l2a", "a2a"]})
    assert isinstance(with_l2l.fusion[1], LaneConvStack)
    # a saved config rebuilds the same model under either name
    saved = json.loads(json.dumps(model.config.to_dict()))
    assert LaneGcnConfig.from_dict(saved) == model.config == BUILDERS[NAME](saved).config
    with pytest.raises(ValueError, match="fusion_order"):
        LaneGcnConfig(fusion_order=("a2l", "m2m"))
    with pytest.raises(ValueError, match="lane_scales"):
        LaneGcnConfig(lane_scales=(2, 1))
    with pytest.raises(ValueError, match="hidden"):
        LaneGcnConfig(hidden=0)
    with pytest.raises(ValueError, match="a2a_radius_m"):
        LaneGcnConfig(a2a_radius_m=0.0)
