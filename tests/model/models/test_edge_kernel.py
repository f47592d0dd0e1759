"""The fused CPU edge kernel (``tofg_model/models/edge_kernel.py``) against the direct per-edge
formula, in float64: values and every gradient, with and without edge types, on graphs with isolated
nodes, self-loops, no edges, and receivers with more edges than one group of four; bit-identical
results run to run and for any thread count; gradcheck; the fallback when no compiler is found."""

from __future__ import annotations

import warnings

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from tofg_model.models import edge_kernel, graph_layer
from tofg_model.models.edge_kernel import group_edges
from tofg_model.models.graph_layer import TofgGraphLayer, _FusedEdgePhiSum, use_fused_kernel

TYPES = 5


def layer_pair(d: int, edge_types: bool, seed: int = 0) -> tuple[TofgGraphLayer, TofgGraphLayer]:
    """The direct formula and the fused form with one state dict, float64, non-trivial LayerNorm."""
    torch.manual_seed(seed)
    direct = TofgGraphLayer(d, TYPES, edge_types, impl="direct").double()
    with torch.no_grad():
        direct.norm.weight.uniform_(0.5, 1.5)
        direct.norm.bias.uniform_(-0.3, 0.3)
    fused = TofgGraphLayer(d, TYPES, edge_types, edge_kernel="fused").double()
    fused.load_state_dict(direct.state_dict())
    return direct, fused


def run(layer: TofgGraphLayer, h: torch.Tensor, edges: torch.Tensor, kinds: torch.Tensor):
    """Output and the gradients of h and of every parameter for a fixed random upstream gradient."""
    h = h.clone().requires_grad_()
    out = layer(h, edges, kinds)
    upstream = torch.randn(out.shape, dtype=out.dtype, generator=torch.Generator().manual_seed(1))
    out.backward(upstream)
    return out.detach(), h.grad, {n: p.grad for n, p in layer.named_parameters()}


def assert_same_function(n: int, edges: torch.Tensor, kinds: torch.Tensor, d: int, edge_types: bool) -> None:
    direct, fused = layer_pair(d, edge_types)
    h = torch.randn(n, d, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    want, got = run(direct, h, edges, kinds), run(fused, h, edges, kinds)
    torch.testing.assert_close(got[0], want[0], rtol=0, atol=1e-11)
    torch.testing.assert_close(got[1], want[1], rtol=0, atol=1e-11)
    for name, grad in want[2].items():
        torch.testing.assert_close(got[2][name], grad, rtol=1e-10, atol=1e-11, msg=name)


GRAPHS = {
    # receiver 1 gets 9 edges (two full groups of four and one more), node 3 is isolated, 4 -> 4 a self-loop
    "mixed": ([[0, 2, 4, 0, 2, 4, 5, 5, 0, 4, 1], [1, 1, 1, 1, 1, 1, 1, 1, 1, 4, 0]], 6),
    "self-loops only": ([[0, 1, 2], [0, 1, 2]], 3),
    "no edges": ([[], []], 4),
    "duplicate edges": ([[2, 2, 2, 2, 2], [0, 0, 0, 0, 0]], 3),
}


@pytest.mark.parametrize("edge_types", [False, True])
@pytest.mark.parametrize("graph", sorted(GRAPHS))
def test_fused_layer_equals_the_direct_formula(graph, edge_types):
    pairs, n = GRAPHS[graph]
    edges = torch.tensor(pairs, dtype=torch.int64).reshape(2, -1)
    kinds = torch.arange(edges.shape[1], dtype=torch.int64) % TYPES
    assert_same_function(n, edges, kinds, d=8, edge_types=edge_types)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 40), e=st.integers(0, 200), d=st.sampled_from([1, 3, 8, 20]), edge_types=st.booleans(),
       seed=st.integers(0, 2**31 - 1))
def test_fused_layer_equals_the_direct_formula_on_random_graphs(n, e, d, edge_types, seed):
    g = torch.Generator().manual_seed(seed)
    edges = torch.randint(0, n, (2, e), generator=g)
    kinds = torch.randint(0, TYPES, (e,), generator=g)
    assert_same_function(n, edges, kinds, d, edge_types)


def big_graph(n: int = 3000, e: int = 40000):
    g = torch.Generator().manual_seed(5)
    return torch.randn(n, 32, generator=g), torch.randint(0, n, (2, e), generator=g), torch.randint(0, TYPES, (e,), generator=g)


def test_fused_results_are_bit_identical_run_to_run_and_for_any_thread_count():
    h, edges, kinds = big_graph()  # large enough to be split over threads
    _, layer = layer_pair(32, edge_types=True)
    layer = layer.float()
    before = torch.get_num_threads()
    runs = []
    try:
        for threads in (1, 2, 2, 3):
            torch.set_num_threads(threads)
            runs.append(run(layer, h, edges, kinds))
    finally:
        torch.set_num_threads(before)
    for out, grad_h, grads in runs[1:]:
        assert torch.equal(out, runs[0][0])
        assert torch.equal(grad_h, runs[0][1])
        assert all(torch.equal(grads[name], runs[0][2][name]) for name in grads)


def test_fused_function_passes_gradcheck():
    torch.manual_seed(0)
    n, e, d = 7, 23, 4
    ac = torch.randn(n, 2 * d, dtype=torch.float64, requires_grad=True)
    table = torch.randn(3, d, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(d, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(d, dtype=torch.float64, requires_grad=True)
    groups = group_edges(torch.randint(0, n, (2, e)), torch.randint(0, 3, (e,)), n)
    assert torch.autograd.gradcheck(lambda *args: _FusedEdgePhiSum.apply(*args, groups, 1e-5),
                                    (ac, table, weight, bias))


def test_edge_groups_are_csr_in_edge_order():
    edges = torch.tensor([[3, 0, 1, 0, 2], [1, 2, 1, 0, 1]])
    groups = group_edges(edges, torch.tensor([0, 1, 2, 3, 4]), 4)
    assert groups.by_dst_ptr.tolist() == [0, 1, 4, 5, 5]
    assert groups.by_dst_src.tolist() == [0, 3, 1, 2, 0]  # receiver 1's senders in edge order: 3, 1, 2
    assert groups.by_dst_type.tolist() == [3, 0, 2, 4, 1]
    assert groups.by_src_ptr.tolist() == [0, 2, 3, 4, 5]
    assert groups.by_src_dst.tolist() == [2, 0, 1, 1, 1]
    assert groups.in_degree().tolist() == [1, 3, 1, 0]


@pytest.fixture
def no_compiler(monkeypatch, tmp_path):
    """A fresh kernel cache and a compiler that does not exist."""
    monkeypatch.setenv("TOFG_KERNEL_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler-tofg")
    monkeypatch.setattr(graph_layer, "_warned_fallback", False)
    edge_kernel._library.cache_clear()
    yield
    edge_kernel._library.cache_clear()


def test_without_a_compiler_auto_falls_back_with_one_warning_and_fused_refuses(no_compiler):
    assert not edge_kernel.available()
    assert "no-such-compiler-tofg" in edge_kernel.unavailable_reason()
    h = torch.zeros(2, 4)
    with pytest.warns(UserWarning, match="fused edge kernel is unavailable"):
        assert not use_fused_kernel("auto", h)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not use_fused_kernel("auto", h)  # warned once
    with pytest.raises(RuntimeError, match="no-such-compiler-tofg"):
        use_fused_kernel("fused", h)
    layer = TofgGraphLayer(4, TYPES)  # auto: the torch form still computes the layer
    assert layer(torch.randn(3, 4), torch.tensor([[0, 1], [1, 2]]), torch.tensor([0, 1])).shape == (3, 4)


def test_the_kernel_builds_into_the_kernel_folder(monkeypatch, tmp_path):
    monkeypatch.setenv("TOFG_KERNEL_DIR", str(tmp_path))
    edge_kernel._library.cache_clear()
    try:
        assert edge_kernel.available(), edge_kernel.unavailable_reason()
        # the library and the sidecar recording its sha256; no temporary files left
        assert sorted(p.suffix for p in tmp_path.iterdir()) == [".json", ".so"]
    finally:
        edge_kernel._library.cache_clear()


def test_fused_applies_only_to_cpu_floating_tensors():
    assert not use_fused_kernel("auto", torch.zeros(2, 2, dtype=torch.bfloat16))
    assert not use_fused_kernel("torch", torch.zeros(2, 2))
    with pytest.raises(ValueError, match="CPU float32"):
        use_fused_kernel("fused", torch.zeros(2, 2, dtype=torch.float16))


def test_indices_the_kernel_cannot_check_are_refused_before_it_runs():
    kinds = torch.zeros(2, dtype=torch.int64)
    with pytest.raises(ValueError, match=r"outside \[0, 3\)"):
        group_edges(torch.tensor([[0, 3], [1, 0]]), kinds, 3)
    with pytest.raises(ValueError, match="outside"):
        group_edges(torch.tensor([[0, -1], [1, 0]]), kinds, 3)
    with pytest.raises(ValueError, match="negative edge type"):
        group_edges(torch.tensor([[0, 1], [1, 0]]), torch.tensor([0, -2]), 3)
    _, fused = layer_pair(4, edge_types=True)
    with pytest.raises(ValueError, match=f"edge type {TYPES} but {TYPES} types"):
        fused(torch.randn(3, 4, dtype=torch.float64), torch.tensor([[0, 1], [1, 0]]), torch.tensor([0, TYPES]))


def test_int32_indices_are_read_as_int64():
    edges = torch.tensor([[0, 2, 1], [1, 1, 0]])
    kinds = torch.tensor([0, 1, 2])
    wide, narrow = group_edges(edges, kinds, 3), group_edges(edges.int(), kinds.int(), 3)
    for name in ("by_dst_ptr", "by_dst_src", "by_dst_type", "by_src_ptr", "by_src_dst", "by_src_type",
                 "by_src_dst_pos"):
        assert getattr(narrow, name).dtype == torch.int64 and torch.equal(getattr(narrow, name), getattr(wide, name))
