"""Reference predictors and the constant-velocity prior: exact values on constructed samples (worked
out by hand below), the prior read from the TOFG equal to the one from the agent history, and every
residual model starting exactly at constant velocity."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tofg_data.tofg.sample import FEATURE
from tofg_model.data.batch import collate
from tofg_model.metrics import trajectory_errors
from tofg_model.models import MODELS, REFERENCES, build_model
from tofg_model.models.parameters import count_parameters
from tofg_model.models.prior import history_prior, tofg_prior

HISTORY_STEP_S = 0.375


def constructed_sample(velocity: tuple[float, float], yaw_rate: float, others: int = 0) -> dict[str, np.ndarray]:
    """The ego at the origin heading along +x at t0 with ``velocity`` (ego frame), its yaw
    ``-yaw_rate * 0.375 s`` one history frame earlier; three current-frame TOFG nodes occupied by
    it (backward flow = minus its velocity), ``others`` parked agents; the target is constant
    velocity shifted 1 m to the left at every step."""
    t = (np.arange(5) - 4) * HISTORY_STEP_S
    history = np.zeros((1 + others, 5, 7), np.float32)
    history[0, :, 0], history[0, :, 1] = velocity[0] * t, velocity[1] * t
    history[0, :, 2] = yaw_rate * t
    history[0, :, 3:5] = velocity
    history[0, :, 5:] = (5.0, 2.0)
    for a in range(1, 1 + others):
        history[a, :, :2] = (10.0 * a, 5.0)
        history[a, :, 5:] = (4.0, 2.0)
    nodes = np.zeros((2 * 4, 16), np.float32)  # 4 segments, 2 frames; the ego in segments 1-3 now
    ego_nodes = np.array([5, 6, 7], np.int32)
    nodes[ego_nodes, FEATURE["occupied"]] = 1
    nodes[ego_nodes, FEATURE["occupant_is_ego"]] = 1
    nodes[ego_nodes, FEATURE["flow_vx"]] = -velocity[0]
    nodes[ego_nodes, FEATURE["flow_vy"]] = -velocity[1]
    j = np.arange(1, 13) * 0.5
    target = np.stack([velocity[0] * j, velocity[1] * j + 1.0, np.zeros(12)], axis=1).astype(np.float32)
    return {
        "node_features": nodes, "edge_index": np.zeros((2, 0), np.int32), "edge_type": np.zeros(0, np.uint8),
        "ego_nodes": ego_nodes, "target": target, "agent_history": history,
        "agent_valid": np.ones((1 + others, 5), bool), "lane_features": np.zeros((0, 10), np.float32),
        "lane_edge_index": np.zeros((2, 0), np.int32), "lane_edge_type": np.zeros(0, np.uint8),
        "lane_ids": np.zeros(0, np.int64),
    }


@pytest.fixture
def batch():
    # sample 0: 5 m/s straight ahead, turning left at 0.25 rad/s, two other agents (so sample 1's ego
    # is agent row 3 of the batch); sample 1: (6, 1.5) m/s, no turn
    return collate([constructed_sample((5.0, 0.0), 0.25, others=2), constructed_sample((6.0, 1.5), 0.0, others=1)])


def test_constant_velocity_is_exact(batch):
    pred = build_model("constant-velocity")(batch)
    j = torch.arange(1, 13) * 0.5
    torch.testing.assert_close(pred[0], torch.stack([5.0 * j, 0 * j, 0 * j], 1))
    torch.testing.assert_close(pred[1], torch.stack([6.0 * j, 1.5 * j, 0 * j], 1))
    errors = trajectory_errors(pred, batch.target)  # the target is 1 m to the left at every step
    torch.testing.assert_close(errors["ade"], torch.ones(2))
    torch.testing.assert_close(errors["fde"], torch.ones(2))


def test_constant_turn_rate_is_exact(batch):
    pred = build_model("constant-turn-rate")(batch)
    # 5 m/s along +x turning at 0.25 rad/s: a circle of radius 20 m, at t: 20 (sin 0.25 t, 1 - cos 0.25 t)
    assert pred[0, -1, 0].item() == pytest.approx(20 * math.sin(1.5), abs=1e-4)  # 19.9499 m at 6 s
    assert pred[0, -1, 1].item() == pytest.approx(20 * (1 - math.cos(1.5)), abs=1e-4)  # 18.5853 m
    assert pred[0, -1, 2].item() == pytest.approx(1.5, abs=1e-5)
    assert pred[0, 0, 0].item() == pytest.approx(20 * math.sin(0.125), abs=1e-4)  # 0.5 s: 2.4935 m
    # no turn: exactly constant velocity
    torch.testing.assert_close(pred[1], build_model("constant-velocity")(batch)[1])


def test_stationary_stays_put(batch):
    pred = build_model("stationary")(batch)
    torch.testing.assert_close(pred, torch.zeros(2, 12, 3))
    # ADE of standing still against the target (5 m/s, 1 m left): mean over j of sqrt((2.5 j)^2 + 1)
    expected = np.mean([math.hypot(2.5 * j, 1.0) for j in range(1, 13)])
    assert trajectory_errors(pred, batch.target)["ade"][0].item() == pytest.approx(expected, rel=1e-6)


def test_references_have_no_parameters_and_are_not_trainable_models():
    for name in REFERENCES:
        assert count_parameters(build_model(name)) == 0
        assert name not in MODELS


def test_the_tofg_prior_equals_the_history_prior(batch):
    torch.testing.assert_close(tofg_prior(batch, 12), history_prior(batch, 12))
    # a sample whose ego occupies no node gets the stationary prior
    alone = constructed_sample((5.0, 0.0), 0.0)
    alone["ego_nodes"] = np.zeros(0, np.int32)
    torch.testing.assert_close(tofg_prior(collate([alone]), 12), torch.zeros(1, 12, 3))


@pytest.mark.parametrize("name", sorted(MODELS))
def test_every_residual_model_starts_at_constant_velocity(samples, name):
    batch = collate(samples[:2])
    torch.manual_seed(0)
    model = build_model(name).eval()
    with torch.no_grad():
        torch.testing.assert_close(model(batch), build_model("constant-velocity")(batch), rtol=0, atol=1e-5)
    absolute = build_model(name, {"output": "absolute"}).eval()
    with torch.no_grad():
        assert not torch.allclose(absolute(batch), build_model("constant-velocity")(batch), atol=1e-2)
