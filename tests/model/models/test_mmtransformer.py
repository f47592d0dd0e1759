"""mmTransformer: shapes on real and hand-made samples, the forward pass as the highest-confidence
proposal, gradients to every parameter, no leakage across the samples of a batch, the mode loss,
polylines, padding and masked attention by hand, configs, the parameter count of the default
configuration (overfitting: test_learning.py)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from tests.model.conftest import randomise_zeroed_heads
from tests.model.models.test_hivt import as_float64, check_prediction, hand_made_sample
from tofg_model.data.batch import collate
from tofg_model.loss import imitation_loss
from tofg_model.models.parameters import count_parameters
from tofg_model.models.mmtransformer import (NAME, Attention, MmTransformer, MmTransformerConfig, mode_loss,
                                             pad_by_sample, parameter_breakdown, polylines)

TINY = {"hidden": 16, "heads": 2, "ffn": 32, "proposals": 3, "motion_encoder_layers": 1, "motion_decoder_layers": 1,
        "lane_encoder_layers": 1, "lane_decoder_layers": 1, "social_layers": 1, "subgraph_hidden": 8,
        "position_hidden": 8, "confidence_hidden": 8, "polyline_vectors": 4}


def tiny_model(seed: int = 0, dtype: torch.dtype = torch.float64, **overrides: object) -> MmTransformer:
    torch.manual_seed(seed)
    return randomise_zeroed_heads(MmTransformer(MmTransformerConfig(**{**TINY, **overrides}))).to(dtype)


def test_output_shapes_on_real_and_hand_made_samples(samples):
    model = tiny_model(dtype=torch.float32).eval()
    batch = collate(samples[:3])
    modes, logits = model.forward_modes(batch)
    assert modes.shape == (3, 3, 12, 3) and logits.shape == (3, 3) and modes.dtype == torch.float32
    assert torch.isfinite(modes).all() and torch.isfinite(logits).all()
    pred = model(batch)
    check_prediction(pred, 3)
    # the forward pass is the proposal of the largest logit
    assert torch.equal(pred, modes[torch.arange(3), logits.argmax(1)])
    check_prediction(model(collate([hand_made_sample(0, 0, ())])), 1)
    hand = [hand_made_sample(1, 3, (4, 12)), hand_made_sample(2, 0, ()), hand_made_sample(3, 1, (1,), missing=True)]
    check_prediction(model(collate(hand)), 3)
    check_prediction(model(collate([samples[0], *hand])), 4)


def test_every_parameter_receives_a_gradient(samples):
    """Through the mode loss (the confidence head learns only through it)."""
    batch = as_float64(collate([samples[0], hand_made_sample(3, 2, (3, 5), missing=True), samples[2]]))
    model = tiny_model()
    mode_loss(*model.forward_modes(batch), batch.target).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_a_batch_equals_its_samples_run_alone(samples):
    model = tiny_model().eval()
    group = [samples[0], hand_made_sample(4, 2, (6,), missing=True), hand_made_sample(5, 0, ()), samples[1]]
    modes, logits = model.forward_modes(as_float64(collate(group)))
    alone = [model.forward_modes(as_float64(collate([s]))) for s in group]
    torch.testing.assert_close(modes, torch.cat([m for m, _ in alone]), rtol=0, atol=1e-10)
    torch.testing.assert_close(logits, torch.cat([lg for _, lg in alone]), rtol=0, atol=1e-10)
    # changing the other samples' agents and lanes leaves the first one's outputs exactly as they were
    moved = [dict(s, agent_history=s["agent_history"] * 1.5, lane_features=s["lane_features"] * 0.5)
             for s in group[1:]]
    other_modes, other_logits = model.forward_modes(as_float64(collate([group[0], *moved])))
    assert torch.equal(other_modes[0], modes[0]) and torch.equal(other_logits[0], logits[0])


def test_mode_loss_by_hand():
    """Two samples, two proposals: the winner by imitation cost (heading included), its imitation
    loss, plus the weighted cross-entropy towards it."""
    target = torch.zeros(2, 12, 3, dtype=torch.float64)
    modes = torch.zeros(2, 2, 12, 3, dtype=torch.float64)
    modes[0, 0, :, 0] = 1.0  # cost 12
    modes[0, 1, :, 2] = 0.5  # cost 6 with heading weight 1: the winner
    modes[1, 0, :, 1] = 0.25  # cost 3: the winner
    modes[1, 1, :, 0] = 2.0  # cost 24
    logits = torch.tensor([[0.0, 1.0], [2.0, -1.0]], dtype=torch.float64)
    ce = F.cross_entropy(logits, torch.tensor([1, 0]))
    torch.testing.assert_close(mode_loss(modes, logits, target), torch.tensor((6.0 + 3.0) / 2).double() + ce)
    # without the heading term the first sample's winner is proposal 1 still (cost 0)
    torch.testing.assert_close(mode_loss(modes, logits, target, heading_weight=0.0, confidence_weight=2.0),
                               torch.tensor(1.5).double() + 2 * ce)
    assert mode_loss(modes, logits, target).item() == pytest.approx(
        imitation_loss(modes[[0, 1], [1, 0]], target).item() + ce.item())
    # the distance-based target: softmax(-ADE / 1 m) over the proposals (ADEs 1 and 0 m; 0.25 and 2 m)
    soft = torch.softmax(-torch.tensor([[1.0, 0.0], [0.25, 2.0]], dtype=torch.float64), dim=1)
    soft_ce = -(soft * torch.log_softmax(logits, dim=1)).sum(1).mean()
    torch.testing.assert_close(mode_loss(modes, logits, target, temperature_m=1.0),
                               torch.tensor((6.0 + 3.0) / 2).double() + soft_ce)
    # plus the most confident proposal's own imitation loss: here proposal 0 of both samples (costs 12 and 3)
    wrong = torch.tensor([[1.0, 0.0], [2.0, -1.0]], dtype=torch.float64)
    torch.testing.assert_close(mode_loss(modes, wrong, target, selected_weight=0.5),
                               torch.tensor((6.0 + 3.0) / 2 + 0.5 * (12.0 + 3.0) / 2).double()
                               + F.cross_entropy(wrong, torch.tensor([1, 0])))
    with pytest.raises(ValueError, match="do not match"):
        mode_loss(modes, logits[:, :1], target)


def test_polylines_by_hand():
    """Lanes change, the sample changes (same lane id), and a long lane is cut every 3 nodes."""
    ids = torch.tensor([7, 7, 7, 7, 7, 8, 8, 8, 8, 8])
    owner = torch.tensor([0, 0, 0, 0, 0, 0, 0, 1, 1, 1])
    assert polylines(ids, owner, 3).tolist() == [0, 0, 0, 1, 1, 2, 2, 3, 3, 3]
    assert polylines(ids[:0], owner[:0], 3).tolist() == []


def test_padding_and_masked_attention_by_hand():
    values = torch.arange(10.0).view(5, 2)
    padded, valid, slot = pad_by_sample(values, torch.tensor([0, 0, 0, 2, 2]), 3)
    assert padded.shape == (3, 3, 2) and slot.tolist() == [0, 1, 2, 0, 1]
    assert valid.tolist() == [[True, True, True], [False, False, False], [True, True, False]]
    assert torch.equal(padded[torch.tensor([0, 0, 0, 2, 2]), slot], values)
    assert (padded[1] == 0).all() and (padded[2, 2] == 0).all()
    torch.manual_seed(0)
    attention = Attention(2, 1, 0.0).double()
    query, key = torch.randn(3, 4, 2).double(), torch.randn(3, 3, 2).double()
    out = attention(query, key, valid)
    # a sample without keys gets the output bias; masked keys are ignored exactly
    assert torch.equal(out[1], attention.out.bias.expand(4, -1))
    torch.testing.assert_close(out[2:], attention(query[2:], key[2:, :2]), rtol=0, atol=1e-12)
    assert torch.isfinite(out).all()


def test_config_validation():  # round trips of every model: test_registry.py
    assert NAME == "mmtransformer" and MmTransformer(MmTransformerConfig(**TINY)).config == MmTransformerConfig(**TINY)
    with pytest.raises(ValueError, match="not divisible"):
        MmTransformerConfig(hidden=30, heads=4)
    with pytest.raises(ValueError, match="proposals must be an int >= 1"):
        MmTransformerConfig(proposals=0)


def test_parameter_count_of_the_default_configuration():
    """6 proposals, 2 + 2 motion, 1 lane encoder, 2 lane decoder, 1 social layer: near the TOFG
    paper's 1.6M."""
    counts = parameter_breakdown(MmTransformer())
    print(f"mmTransformer default parameters: {counts['total']:,} ({counts})")
    assert counts == {"motion": 690_496, "map": 541_440, "social": 256_384, "heads": 145_317, "total": 1_633_637}
    assert counts["total"] == count_parameters(MmTransformer())
    assert abs(counts["total"] - 1_600_000) <= 0.1 * 1_600_000
