"""TOFG-GAT: shapes, gradients to every parameter, invariance to the node order within a sample, no
leakage across the samples of a batch, the optimised graph layer against the direct formula (and
its recomputing backward against autograd), the segment softmax, parameter counts and configs (overfitting:
test_learning.py). Real samples: fast-preset TOFGs of the ``exact_scenes`` world;
tiny widths keep it quick."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from tofg_data.tofg.sample import EdgeType
from tofg_model.data.batch import TofgBatch, collate
from tofg_model.loss import imitation_loss
from tofg_model.models import MODELS, build_model
from tofg_model.models.graph_layer import TofgGraphLayer, _EdgePhiSum
from tofg_model.models.ops import segment_softmax
from tofg_model.models.parameters import count_parameters
from tofg_model.models.tofg_gat import LITERAL_TOFG_GAT, PAPER_542K, TofgGat, TofgGatConfig, parameter_breakdown
from tests.model.conftest import randomise_zeroed_heads

TINY = {"hidden": 16, "heads": 2, "embed_hidden": 16, "decoder_hidden": 16}


def tiny_model(seed: int = 0, dtype: torch.dtype = torch.float64, **overrides: object) -> TofgGat:
    torch.manual_seed(seed)
    return randomise_zeroed_heads(TofgGat(TofgGatConfig(**{**TINY, **overrides}))).to(dtype)


def as_dtype(batch: TofgBatch, dtype: torch.dtype = torch.float64) -> TofgBatch:
    return replace(batch, x=batch.x.to(dtype), target=batch.target.to(dtype))


def permuted(sample: dict[str, np.ndarray], seed: int) -> dict[str, np.ndarray]:
    """The same sample with its nodes renumbered by a random permutation (edges and ego nodes follow)."""
    order = np.random.default_rng(seed).permutation(len(sample["node_features"]))  # new node k = old order[k]
    new_index = np.empty_like(order)
    new_index[order] = np.arange(len(order))
    out = dict(sample)
    out["node_features"] = sample["node_features"][order]
    out["edge_index"] = new_index[sample["edge_index"]].astype(np.int32)
    out["ego_nodes"] = np.sort(new_index[sample["ego_nodes"]]).astype(np.int32)
    return out


def test_output_shape_and_ranges(samples):
    batch = collate(samples[:3])
    model = tiny_model(dtype=torch.float32)
    pred, weights = model.attend(batch)
    assert pred.shape == (3, 12, 3) and pred.dtype == torch.float32
    assert torch.isfinite(pred).all()
    assert (pred[..., 2] >= -math.pi).all() and (pred[..., 2] < math.pi).all()
    assert weights.shape == (batch.x.shape[0], 2)
    # each head's weights sum to 1 over each sample's own nodes
    per_sample = torch.zeros(3, 2, dtype=weights.dtype).index_add(0, batch.batch, weights)
    torch.testing.assert_close(per_sample, torch.ones(3, 2), rtol=0, atol=1e-5)
    assert torch.equal(model(batch), pred)


def test_registry_builds_tofg_gat_from_config_dicts():
    assert "tofg-gat" in MODELS
    model = build_model("tofg-gat", TINY)
    assert isinstance(model, TofgGat) and model.config == TofgGatConfig(**TINY)
    assert build_model("tofg-gat").config == TofgGatConfig()
    assert TofgGatConfig.from_dict(PAPER_542K.to_dict()) == PAPER_542K
    with pytest.raises(ValueError, match="not divisible"):
        TofgGatConfig(hidden=30, heads=4)
    with pytest.raises(ValueError, match="graph_impl"):
        TofgGatConfig(graph_impl="fast")


def test_parameter_counts_of_the_default_and_the_542k_configuration():
    """The arithmetic of tofg_model/models/README.md."""
    embed = 16 * 128 + 128 + 3 * (128 * 128 + 128)
    layer = (256 * 128 + 128) + 2 * 128 + (128 * 128 + 128)
    attention = 4 * (128 * 128 + 128)
    decoder = 2 * (128 * 128 + 128) + 128 * 36 + 36
    default = parameter_breakdown(TofgGat(TofgGatConfig(**LITERAL_TOFG_GAT)))
    assert default == {"embed": embed, "graph": 4 * layer, "no_ego_query": 128, "attention": attention,
                       "decoder": decoder, "total": 354_212}
    # the conditioned default adds the ego-history projection (5 frames x 128 -> 128), three
    # LayerNorms around the attention (nodes, query, decoder input) and one before each of the
    # five hidden ReLUs of the embedding and decoder MLPs
    conditioned = parameter_breakdown(TofgGat())
    assert conditioned["ego_history"] == 5 * 128 * 128 + 128
    assert conditioned["node_norm"] == conditioned["query_norm"] == conditioned["decoder_norm"] == 2 * 128
    assert conditioned["embed"] == embed + 3 * 2 * 128 and conditioned["decoder"] == decoder + 2 * 2 * 128
    assert conditioned["total"] == 354_212 + 5 * 128 * 128 + 128 + 3 * 2 * 128 + 5 * 2 * 128 == 438_308
    wide = parameter_breakdown(TofgGat(PAPER_542K))
    assert wide["embed"] == 16 * 256 + 256 + 2 * (256 * 256 + 256) + 256 * 128 + 128 == 168_832
    assert wide["decoder"] == 128 * 256 + 256 + 256 * 256 + 256 + 256 * 36 + 36 == 108_068
    assert wide["total"] == count_parameters(TofgGat(PAPER_542K)) == 541_732
    assert round(wide["total"], -3) == 542_000
    with_types = count_parameters(TofgGat(TofgGatConfig(edge_types=True)))
    assert with_types - conditioned["total"] == 4 * len(EdgeType) * 128


def test_every_parameter_receives_a_gradient(samples):
    """Edge-type vectors on, and one sample without ego nodes, so the no-ego query is used too."""
    no_ego = dict(samples[1], ego_nodes=np.zeros(0, dtype=np.int32))
    batch = as_dtype(collate([samples[0], no_ego, samples[2]]))
    model = tiny_model(edge_types=True)
    imitation_loss(model(batch), batch.target).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_ego_track_reads_the_egos_logged_history_and_only_with_the_switch(samples):
    """ego_track: every parameter of its MLP gets a gradient, and moving the ego's logged history
    (agent row 0) changes the prediction; without the switch the history is not read at all."""
    batch = as_dtype(collate(samples[:2]))
    moved = replace(batch, agent_history=batch.agent_history.clone())
    first = torch.tensor([0, int((batch.agent_batch == 0).sum())])
    moved.agent_history[first, :, 3] += 1.0  # the ego's vx in every history frame
    with_track = tiny_model(ego_track=True)
    imitation_loss(with_track(batch), batch.target).backward()
    for name, p in with_track.ego_track.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert not torch.allclose(with_track(moved), with_track(batch))
    without = tiny_model()
    assert without.ego_track is None
    assert torch.equal(without(moved), without(batch))


def test_node_order_within_a_sample_does_not_change_the_output(samples):
    model = tiny_model(edge_types=True)
    base = model(as_dtype(collate(samples[:2])))
    shuffled = model(as_dtype(collate([permuted(samples[0], 1), permuted(samples[1], 2)])))
    torch.testing.assert_close(shuffled, base, rtol=0, atol=1e-10)


def test_a_batch_equals_its_samples_run_alone(samples):
    model = tiny_model()
    together = model(as_dtype(collate(samples[:2])))
    alone = torch.cat([model(as_dtype(collate([s]))) for s in samples[:2]])
    torch.testing.assert_close(together, alone, rtol=0, atol=1e-10)
    # and changing one sample's nodes leaves the other's prediction exactly as it was
    other = dict(samples[1], node_features=samples[1]["node_features"] * 2)
    assert torch.equal(model(as_dtype(collate([samples[0], other])))[0], together[0])


@pytest.mark.parametrize("edge_types, aggregation", [(False, "sum"), (True, "sum"), (False, "mean")])
def test_optimised_graph_layer_equals_the_direct_formula(samples, edge_types, aggregation):
    """Whole model, one state dict, four ways: outputs and every parameter's gradient agree."""
    batch = as_dtype(collate(samples[:2]))
    results = {}
    variants = {"direct": {"graph_impl": "direct"},
                "torch, edges kept": {"edge_kernel": "torch", "recompute_edges": False},
                "torch, recomputed": {"edge_kernel": "torch", "edge_chunk": 5000},
                "fused": {"edge_kernel": "fused"}}
    for key, overrides in variants.items():
        model = tiny_model(edge_types=edge_types, aggregation=aggregation, **overrides)
        pred = model(batch)
        imitation_loss(pred, batch.target).backward()
        results[key] = pred, {n: p.grad for n, p in model.named_parameters()}
    reference_pred, reference_grads = results["direct"]
    for key in variants:
        pred, grads = results[key]
        torch.testing.assert_close(pred, reference_pred, rtol=0, atol=1e-9)
        for name, grad in grads.items():
            torch.testing.assert_close(grad, reference_grads[name], rtol=1e-9, atol=1e-9, msg=name)


def test_graph_layer_by_hand():
    """Two nodes, one edge 0 -> 1, D = 2, identity-ish weights: the formula evaluated by hand."""
    for impl, kernel in (("direct", "torch"), ("optimised", "torch"), ("optimised", "fused")):
        layer = TofgGraphLayer(2, len(EdgeType), impl=impl, edge_kernel=kernel).double()
        with torch.no_grad():
            layer.w1.weight.copy_(torch.tensor([[1.0, 0, 0, 0], [0, 0, 0, 1.0]]))  # z = (h_i[0], h_j[1])
            layer.w1.bias.zero_()
            layer.w2.weight.copy_(torch.eye(2) * 3)
            layer.w2.bias.fill_(0.5)
        h = torch.tensor([[1.0, 4.0], [2.0, -1.0]], dtype=torch.float64)
        out = layer(h, torch.tensor([[0], [1]]), torch.tensor([0]))
        # z at node 1 = (2, 4): LayerNorm -> (-1, 1) (eps aside), ReLU -> (0, 1), W2 -> (0, 3), + bias once
        ln = 1 / math.sqrt(1 + 1e-5)
        expected = torch.tensor([[1.0, 4.0], [2.0 + 0.5, -1.0 + 3 * ln + 0.5]], dtype=torch.float64)
        torch.testing.assert_close(out, expected, rtol=0, atol=1e-12)


def test_mean_aggregation_by_hand():
    """Node 2 receives two edges (from 0 and 1), node 0 none: the mean halves node 2's summed
    messages, W2's bias included (once, not twice); a node without in-edges keeps h."""
    for impl, kernel in (("direct", "torch"), ("optimised", "torch"), ("optimised", "fused")):
        layers = {}
        for aggregation in ("sum", "mean"):
            layer = TofgGraphLayer(2, len(EdgeType), impl=impl, edge_kernel=kernel, aggregation=aggregation).double()
            with torch.no_grad():
                layer.w1.weight.copy_(torch.tensor([[1.0, 0, 0, 0], [0, 0, 0, 1.0]]))
                layer.w1.bias.zero_()
                layer.w2.weight.copy_(torch.eye(2))
                layer.w2.bias.fill_(0.5)
            layers[aggregation] = layer
        h = torch.tensor([[1.0, 4.0], [2.0, -1.0], [0.0, 3.0]], dtype=torch.float64)
        edges = torch.tensor([[0, 1], [2, 2]])
        summed = layers["sum"](h, edges, torch.tensor([0, 0])) - h
        mean = layers["mean"](h, edges, torch.tensor([0, 0])) - h
        torch.testing.assert_close(mean, summed / torch.tensor([[1.0], [1.0], [2.0]], dtype=torch.float64),
                                   rtol=0, atol=1e-12)
        assert torch.equal(mean[:2], torch.zeros(2, 2, dtype=torch.float64))
        # z at node 2 from node 0: (0, 4) -> LN (-a, a) -> ReLU (0, a); from node 1: (0, -1) -> (b, 0),
        # a and b just under 1 by LayerNorm's eps over the variances 4 and 1/4
        a, b = 1 / math.sqrt(1 + 1e-5 / 4), 1 / math.sqrt(1 + 4e-5)
        torch.testing.assert_close(mean[2], torch.tensor([b / 2 + 0.5, a / 2 + 0.5], dtype=torch.float64),
                                   rtol=0, atol=1e-12)


def test_zero_message_init_starts_every_graph_layer_as_the_identity(samples):
    batch = collate(samples[:2])
    torch.manual_seed(0)
    model = TofgGat(TofgGatConfig(**TINY, message_init="zero"))
    embedded = model.embed(batch.x * model.feature_scale)
    assert torch.equal(model.encode(batch), embedded)


def test_recomputing_edge_function_passes_gradcheck():
    torch.manual_seed(0)
    n, e, d = 6, 15, 4
    a = torch.randn(n, d, dtype=torch.float64, requires_grad=True)
    c = torch.randn(n, d, dtype=torch.float64, requires_grad=True)
    table = torch.randn(3, d, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(d, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(d, dtype=torch.float64, requires_grad=True)
    src, dst, kinds = torch.randint(0, n, (e,)), torch.randint(0, n, (e,)), torch.randint(0, 3, (e,))

    def edge_sum(a, c, table, weight, bias):
        return _EdgePhiSum.apply(a, c, table, src, dst, kinds, weight, bias, 1e-5, 4)  # 4 chunks

    assert torch.autograd.gradcheck(edge_sum, (a, c, table, weight, bias))


def test_segment_softmax_against_dense_softmax_per_segment():
    logits = torch.tensor([[1.0, 1000.0], [2.0, -1000.0], [0.5, 3.0], [-4.0, 999.0], [7.0, 0.0]])
    segment = torch.tensor([0, 1, 0, 0, 1])
    out = segment_softmax(logits, segment, 3)  # segment 2 has no rows
    expected = torch.empty_like(logits)
    for s in (0, 1):
        rows = segment == s
        expected[rows] = torch.softmax(logits[rows], dim=0)
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-7)
    assert torch.isfinite(out).all()
