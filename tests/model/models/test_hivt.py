"""HiVT: shapes on real and hand-made samples, gradients to every parameter, no leakage across the
samples of a batch, equivariance to a rotation and translation of the scene (the local frames),
the within-sample pair construction, configs, the parameter count of the default configuration,
(overfitting: test_learning.py). Also the hand-made samples the mmTransformer tests share."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from tofg_data.tofg.sample import EdgeType
from tofg_model.data.batch import TofgBatch, collate
from tofg_model.loss import imitation_loss
from tofg_model.models.parameters import count_parameters
from tofg_model.models.hivt import NAME, Hivt, HivtConfig, parameter_breakdown, sample_pairs
from tests.model.conftest import randomise_zeroed_heads

TINY = {"hidden": 16, "heads": 2, "temporal_layers": 1, "global_layers": 1, "dropout": 0.0}
HISTORY_STEP_S = 0.375


def hand_made_sample(seed: int, others: int, lane_lengths: tuple[int, ...], missing: bool = False
                     ) -> dict[str, np.ndarray]:
    """A sample with no TOFG nodes: the ego driving along +x to the origin at 8 m/s, ``others``
    agents on straight paths within 30 m, straight lanes of ``lane_lengths`` 2 m nodes each (lane
    id 100 + k, succ / pred edges), a gently curving target. With ``missing`` agent 1 is unseen
    in the two oldest frames."""
    rng = np.random.default_rng(seed)
    steps, t = 5, (np.arange(5) - 4) * HISTORY_STEP_S
    history = np.zeros((1 + others, steps, 7))
    history[0, :, 0], history[0, :, 3], history[0, :, 5:] = 8.0 * t, 8.0, (5.176, 2.297)
    for a in range(1, 1 + others):
        yaw, speed = rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 12.0)
        start = rng.uniform(-30.0, 30.0, 2)
        history[a, :, 0] = start[0] + speed * math.cos(yaw) * t
        history[a, :, 1] = start[1] + speed * math.sin(yaw) * t
        history[a, :, 2] = yaw
        history[a, :, 3:5] = speed * math.cos(yaw), speed * math.sin(yaw)
        history[a, :, 5:] = rng.uniform(3.0, 6.0), rng.uniform(1.5, 2.5)
    valid = np.ones((1 + others, steps), dtype=bool)
    if missing:
        valid[1, :2] = False
        history[1, :2] = 0.0
    lanes, ids, src, dst, kinds = [], [], [], [], []
    for k, n in enumerate(lane_lengths):
        heading = rng.uniform(-math.pi, math.pi)
        direction = np.array([math.cos(heading), math.sin(heading)])
        start, first = rng.uniform(-20.0, 20.0, 2), len(ids)
        for i in range(n):
            lights = np.eye(4)[rng.integers(4)]
            lanes.append(np.concatenate([start + (i + 0.5) * 2.0 * direction, 2.0 * direction, lights,
                                         [rng.integers(2), k % 2]]))
            ids.append(100 + k)
        for i in range(first, first + n - 1):
            src += [i, i + 1]
            dst += [i + 1, i]
            kinds += [EdgeType.SUCC_1, EdgeType.PRED_1]
    j = np.arange(1, 13)
    target = np.stack([4.0 * j, 0.02 * j ** 2, np.arctan(0.01 * j)], axis=1)
    return {
        "node_features": np.zeros((0, 16), np.float32), "edge_index": np.zeros((2, 0), np.int32),
        "edge_type": np.zeros(0, np.uint8), "ego_nodes": np.zeros(0, np.int32), "target": target.astype(np.float32),
        "agent_history": history.astype(np.float32), "agent_valid": valid,
        "lane_features": np.array(lanes, np.float32).reshape(-1, 10),
        "lane_edge_index": np.array([src, dst], np.int32).reshape(2, -1), "lane_edge_type": np.array(kinds, np.uint8),
        "lane_ids": np.array(ids, np.int64),
    }


def as_float64(batch: TofgBatch) -> TofgBatch:
    return replace(batch, agent_history=batch.agent_history.double(), lane_features=batch.lane_features.double(),
                   target=batch.target.double())


def tiny_model(seed: int = 0, dtype: torch.dtype = torch.float64, **overrides: object) -> Hivt:
    torch.manual_seed(seed)
    return randomise_zeroed_heads(Hivt(HivtConfig(**{**TINY, **overrides}))).to(dtype)


def check_prediction(pred: torch.Tensor, samples: int) -> None:
    assert pred.shape == (samples, 12, 3)
    assert torch.isfinite(pred).all()
    assert (pred[..., 2] >= -math.pi).all() and (pred[..., 2] < math.pi).all()


def test_output_shapes_on_real_and_hand_made_samples(samples):
    model = tiny_model(dtype=torch.float32).eval()
    pred = model(collate(samples[:3]))
    assert pred.dtype == torch.float32
    check_prediction(pred, 3)
    # the ego alone with no lanes; mixed sizes, one without lanes, one with a half-seen agent
    check_prediction(model(collate([hand_made_sample(0, 0, ())])), 1)
    hand = [hand_made_sample(1, 3, (4, 12)), hand_made_sample(2, 0, ()), hand_made_sample(3, 1, (1,), missing=True)]
    check_prediction(model(collate(hand)), 3)
    check_prediction(model(collate([samples[0], *hand])), 4)


def test_every_parameter_receives_a_gradient(samples):
    """Agents, lanes and a missing step (the temporal padding token) all present."""
    batch = as_float64(collate([samples[0], hand_made_sample(3, 2, (3, 5), missing=True), samples[2]]))
    model = tiny_model()
    imitation_loss(model(batch), batch.target).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_a_batch_equals_its_samples_run_alone(samples):
    model = tiny_model().eval()
    group = [samples[0], hand_made_sample(4, 2, (6,), missing=True), samples[1]]
    together = model(as_float64(collate(group)))
    alone = torch.cat([model(as_float64(collate([s]))) for s in group])
    torch.testing.assert_close(together, alone, rtol=0, atol=1e-10)
    # moving the other samples' agents and lanes leaves the first prediction exactly as it was
    moved = [dict(s, agent_history=s["agent_history"] * 1.5, lane_features=s["lane_features"] * 0.5)
             for s in group[1:]]
    assert torch.equal(model(as_float64(collate([group[0], *moved])))[0], together[0])


def transformed(sample: dict[str, np.ndarray], angle: float, shift: tuple[float, float]) -> dict[str, np.ndarray]:
    """The sample with its whole scene rotated by ``angle`` about the origin, then shifted."""
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    history = sample["agent_history"].astype(np.float64)
    valid = sample["agent_valid"]
    history[..., :2] = history[..., :2] @ rot.T + np.array(shift)
    history[..., 2] += angle
    history[..., 3:5] = history[..., 3:5] @ rot.T
    history[~valid] = 0.0  # a missing step stays all zero
    lanes = sample["lane_features"].astype(np.float64)
    lanes[:, :2] = lanes[:, :2] @ rot.T + np.array(shift)
    lanes[:, 2:4] = lanes[:, 2:4] @ rot.T
    return dict(sample, agent_history=history, lane_features=lanes)


def test_prediction_turns_and_moves_with_the_scene(samples):
    """Every agent is encoded in its own frame: rotating and shifting the scene rotates and shifts
    the prediction the same way (HiVT's rotation invariance)."""
    model = tiny_model(seed=2).eval()
    group = [samples[3], hand_made_sample(5, 3, (7, 2), missing=True)]
    base = model(as_float64(collate(group)))
    angle, shift = 2.5, (3.0, -7.0)
    moved = model(as_float64(collate([transformed(s, angle, shift) for s in group])))
    c, s = math.cos(angle), math.sin(angle)
    expected_xy = base[..., :2] @ torch.tensor([[c, s], [-s, c]], dtype=torch.float64) + torch.tensor(shift).double()
    torch.testing.assert_close(moved[..., :2], expected_xy, rtol=0, atol=1e-8)
    turn = torch.remainder(moved[..., 2] - base[..., 2] - angle + math.pi, 2 * math.pi) - math.pi
    torch.testing.assert_close(turn, torch.zeros_like(turn), rtol=0, atol=1e-8)


def test_sample_pairs_by_hand():
    rows, cols = sample_pairs(torch.tensor([0, 0, 2]), torch.tensor([0, 1, 1, 2, 2]), 3)
    assert rows.tolist() == [0, 1, 2, 2]
    assert cols.tolist() == [0, 0, 3, 4]
    rows, cols = sample_pairs(torch.tensor([0, 1, 1]), torch.tensor([0, 1, 1]), 2)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0), (1, 1), (1, 2), (2, 1), (2, 2)]


def test_history_length_is_checked(samples):
    batch = collate(samples[:1])
    with pytest.raises(ValueError, match="built for 6 history steps, the batch has 5"):
        Hivt(HivtConfig(**{**TINY, "history_steps": 6}))(batch)


def test_config_validation():  # round trips of every model: test_registry.py
    assert NAME == "hivt" and Hivt(HivtConfig(**TINY)).config == HivtConfig(**TINY)
    with pytest.raises(ValueError, match="not divisible"):
        HivtConfig(hidden=30, heads=8)
    with pytest.raises(ValueError, match="dropout"):
        HivtConfig(dropout=1.0)


def test_parameter_count_of_the_default_configuration():
    """HiVT-128 with 2 temporal and 2 global layers, one mode: near the TOFG paper's 1.7M."""
    counts = parameter_breakdown(Hivt())
    print(f"HiVT default parameters: {counts['total']:,} ({counts})")
    assert counts == {"agent_agent": 318_464, "temporal": 397_824, "agent_lane": 283_520, "global": 612_864,
                      "decoder": 72_880, "total": 1_685_552}
    assert counts["total"] == count_parameters(Hivt())
    assert abs(counts["total"] - 1_700_000) <= 0.1 * 1_700_000
