"""The TOFG graph layer of the paper (eq. 1), ``h'_i = h_i + sum_j phi([h_i || h_j] W1) W2`` with
phi = LayerNorm + ReLU, in two forms that compute the same function:

- ``direct``: the formula as written, per edge: concatenate, matmul W1, phi, matmul W2, sum into i.
  O(D^2) work and O(D) memory saved for backward per edge. The reference the tests compare against.
- ``optimised`` (default): ``[h_i || h_j] W1 = h_i W1a + h_j W1b`` is computed as two per-node
  products gathered per edge, and W2 is applied after aggregation, on nodes
  (``sum_j phi(z_ij) W2 = (sum_j phi(z_ij)) W2``). Both rewrites are exact; what is left per edge is a
  gather-add and the LayerNorm + ReLU of a D-vector, O(D). That per-edge part runs either in the
  fused CPU kernel (``edge_kernel``: one pass per receiver, edges grouped once per batch; the
  default on CPU) or in torch: with ``recompute_edges`` in chunks of edges inside one autograd
  function that keeps only node-sized tensors and recomputes each chunk in backward (memory
  O(N D + chunk D) instead of O(E D)); without it, plain autograd keeps two (E, D) tensors per layer.

Edges are directed, ``edge_index[0]`` = src = j, ``edge_index[1]`` = dst = i (messages flow into dst).
Aggregation is ``scatter_add`` over rows (``sum_rows``): deterministic on CPU, and there 2-5x faster
than ``index_add`` for (E, D) messages (measured on torch 2.13); it and the other tensor ops the models
share are in ``ops.py``.
"""

from __future__ import annotations

import warnings

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from tofg_model.models import edge_kernel
from tofg_model.models.edge_kernel import EdgeGroups, group_edges
from tofg_model.models.ops import sum_rows

GRAPH_IMPLS = ("optimised", "direct")
EDGE_KERNELS = ("auto", "fused", "torch")
# "sum": eq. 1 as written; "mean": the sum divided by the in-degree, so a layer's update does not
# grow with how many edges a node receives (README.md, Conditioning)
AGGREGATIONS = ("sum", "mean")
# the torch form's edges per chunk when the config leaves it open: on CPU chunks of 8 MB stay in
# cache and reuse heap memory (README.md); on a GPU each chunk costs kernel launches, so fewer, larger
EDGE_CHUNK = {"cpu": 16384, "cuda": 1 << 20}


def _pre_activation(a: Tensor, c: Tensor, type_table: Tensor | None, src: Tensor, dst: Tensor,
                    edge_type: Tensor) -> Tensor:
    """``z_ij = h_i W1a + b1 + h_j W1b (+ t_type)`` for a run of edges, from the per-node products."""
    z = a.index_select(0, dst) + c.index_select(0, src)
    if type_table is not None:
        z = z + type_table.index_select(0, edge_type)
    return z


class _EdgePhiSum(torch.autograd.Function):
    """``s_i = sum_{j -> i} relu(layer_norm(a_i + c_j (+ t_type)))`` chunk by chunk of edges.

    Backward recomputes each chunk's pre-activation and LayerNorm rather than keeping two (E, D)
    activations per layer: at the paper preset a batch of 16 has 1.5-3 M edges, 6-12 GB for four
    layers of D = 128."""

    @staticmethod
    def forward(ctx, a: Tensor, c: Tensor, type_table: Tensor | None, src: Tensor, dst: Tensor, edge_type: Tensor,
                weight: Tensor, bias: Tensor, eps: float, chunk: int) -> Tensor:
        out = torch.zeros_like(a)
        width = (a.shape[1],)
        for lo in range(0, src.shape[0], chunk):
            part = slice(lo, lo + chunk)
            z = _pre_activation(a, c, type_table, src[part], dst[part], edge_type[part])
            sum_rows(out, dst[part], F.layer_norm(z, width, weight, bias, eps).relu_())
        ctx.save_for_backward(a, c, type_table, src, dst, edge_type, weight, bias)
        ctx.eps, ctx.chunk = eps, chunk
        return out

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        a, c, type_table, src, dst, edge_type, weight, bias = ctx.saved_tensors
        grad_a, grad_c = torch.zeros_like(a), torch.zeros_like(c)
        grad_t = torch.zeros_like(type_table) if type_table is not None else None
        grad_w, grad_b = torch.zeros_like(weight), torch.zeros_like(bias)
        weight, bias = weight.detach().requires_grad_(), bias.detach().requires_grad_()
        width = (a.shape[1],)
        for lo in range(0, src.shape[0], ctx.chunk):
            part = slice(lo, lo + ctx.chunk)
            s, d, t = src[part], dst[part], edge_type[part]
            z = _pre_activation(a, c, type_table, s, d, t).requires_grad_()
            # autograd on just this chunk's LayerNorm + ReLU: their fused backward kernels
            with torch.enable_grad():
                y = torch.relu(F.layer_norm(z, width, weight, bias, ctx.eps))
                gz, gw, gb = torch.autograd.grad(y, (z, weight, bias), grad_out.index_select(0, d))
            grad_w += gw
            grad_b += gb
            sum_rows(grad_a, d, gz)
            sum_rows(grad_c, s, gz)
            if grad_t is not None:
                sum_rows(grad_t, t, gz)
        return grad_a, grad_c, grad_t, None, None, None, grad_w, grad_b, None, None


class _FusedEdgePhiSum(torch.autograd.Function):
    """``s_i`` as ``_EdgePhiSum`` computes it, by the fused CPU kernel (``edge_kernel.py``): one pass
    over each receiver's edges, keeping only each edge's LayerNorm mean and 1 / std; the backward
    recomputes the rest the same way."""

    @staticmethod
    def forward(ctx, ac: Tensor, table: Tensor | None, weight: Tensor, bias: Tensor, groups: EdgeGroups,
                eps: float) -> Tensor:
        stats = ac.new_empty((groups.num_edges, 2))
        out = edge_kernel.phi_sum_forward(ac, table, groups, weight, bias, eps, stats)
        ctx.save_for_backward(ac, table, weight, bias, stats)
        ctx.groups = groups
        return out

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        ac, table, weight, bias, stats = ctx.saved_tensors
        grad_ac, grad_t, grad_w, grad_b = edge_kernel.phi_sum_backward(ac, table, ctx.groups, weight, bias, stats,
                                                                       grad_out)
        return grad_ac, grad_t, grad_w, grad_b, None, None


_warned_fallback = False


def use_fused_kernel(choice: str, h: Tensor) -> bool:
    """Whether the layer runs the fused kernel for ``h``: "fused" requires it (CPU, float32 or
    float64, a C compiler); "auto" takes it where it applies and otherwise the torch form, warning
    once if the kernel could not be built; "torch" never."""
    global _warned_fallback
    if choice == "torch":
        return False
    applies = h.device.type == "cpu" and h.dtype in edge_kernel.DTYPES
    if choice == "fused":
        if not applies:
            raise ValueError(f"edge_kernel 'fused' runs on CPU float32 / float64 tensors, got {h.device} {h.dtype}")
        if not edge_kernel.available():
            raise RuntimeError(f"edge_kernel 'fused': {edge_kernel.unavailable_reason()}")
        return True
    if applies and not edge_kernel.available():
        if not _warned_fallback:
            warnings.warn(f"TOFG graph layer: the fused edge kernel is unavailable "
                          f"({edge_kernel.unavailable_reason()}); using the torch form, which is slower")
            _warned_fallback = True
        return False
    return applies


class TofgGraphLayer(nn.Module):
    """One residual TOFG graph layer of width ``hidden``.

    Parameters are the same for both forms (W1 is one ``Linear(2D, D)`` whose first D input
    columns multiply h_i = h_dst), so one state dict runs either way. ``edge_types`` adds a
    learned vector per edge type to the pre-activation ``[h_i || h_j] W1`` (the paper's formula
    has no edge types). Biases: W1's bias is once per edge; W2's bias is inside the sum, so it is
    added in-degree times, in both forms alike."""

    def __init__(self, hidden: int, num_edge_types: int, edge_types: bool = False, impl: str = "optimised",
                 recompute_edges: bool = True, edge_chunk: int | None = None, edge_kernel: str = "auto",
                 aggregation: str = "sum", zero_messages: bool = False) -> None:
        super().__init__()
        if impl not in GRAPH_IMPLS:
            raise ValueError(f"graph layer impl must be one of {GRAPH_IMPLS}, got {impl!r}")
        if aggregation not in AGGREGATIONS:
            raise ValueError(f"graph layer aggregation must be one of {AGGREGATIONS}, got {aggregation!r}")
        if edge_kernel not in EDGE_KERNELS:
            raise ValueError(f"graph layer edge_kernel must be one of {EDGE_KERNELS}, got {edge_kernel!r}")
        if edge_chunk is not None and edge_chunk < 1:
            raise ValueError(f"edge_chunk must be >= 1, got {edge_chunk}")
        self.hidden, self.impl, self.edge_kernel = hidden, impl, edge_kernel
        self.recompute_edges, self.edge_chunk = recompute_edges, edge_chunk
        self.w1 = nn.Linear(2 * hidden, hidden)
        self.norm = nn.LayerNorm(hidden)
        self.w2 = nn.Linear(hidden, hidden)
        self.aggregation = aggregation
        if zero_messages:  # the layer starts as the identity: the residual stream keeps its scale
            nn.init.zeros_(self.w2.weight)
            nn.init.zeros_(self.w2.bias)
        self.type_bias = nn.Embedding(num_edge_types, hidden) if edge_types else None

    def forward(self, h: Tensor, edge_index: Tensor, edge_type: Tensor, groups: EdgeGroups | None = None) -> Tensor:
        """``h`` (N, D), ``edge_index`` (2, E) src -> dst, ``edge_type`` (E,) -> new ``h`` (N, D).
        ``groups``: the same edges grouped (``group_edges``), for the fused kernel; made here when
        not given (a model with several layers makes them once)."""
        if self.impl == "direct":
            return self.forward_direct(h, edge_index, edge_type)
        if use_fused_kernel(self.edge_kernel, h):
            return self.forward_fused(h, groups if groups is not None else group_edges(edge_index, edge_type, len(h)))
        return self.forward_optimised(h, edge_index, edge_type)

    def forward_direct(self, h: Tensor, edge_index: Tensor, edge_type: Tensor) -> Tensor:
        """The formula per edge: ``h_i + sum_j phi([h_i || h_j] W1 (+ t)) W2``."""
        src, dst = edge_index[0], edge_index[1]
        z = self.w1(torch.cat([h.index_select(0, dst), h.index_select(0, src)], dim=1))
        if self.type_bias is not None:
            z = z + self.type_bias(edge_type)
        messages = self.w2(torch.relu(self.norm(z)))
        update = torch.zeros_like(h).scatter_add(0, dst[:, None].expand_as(messages), messages)
        return h + self._aggregate(update, torch.bincount(dst, minlength=h.shape[0]))

    def forward_optimised(self, h: Tensor, edge_index: Tensor, edge_type: Tensor) -> Tensor:
        """Same result with O(D) work per edge: per-node halves of W1, W2 after aggregation."""
        src, dst = edge_index[0], edge_index[1]
        d = self.hidden
        a = F.linear(h, self.w1.weight[:, :d], self.w1.bias)  # the h_i (receiver) half, with W1's bias
        c = F.linear(h, self.w1.weight[:, d:])  # the h_j (sender) half
        table = self.type_bias.weight if self.type_bias is not None else None
        # recomputing only saves memory that autograd would keep: without gradients the plain path is faster
        if self.recompute_edges and torch.is_grad_enabled():
            chunk = self.edge_chunk or EDGE_CHUNK.get(h.device.type, EDGE_CHUNK["cpu"])
            summed = _EdgePhiSum.apply(a, c, table, src, dst, edge_type, self.norm.weight, self.norm.bias,
                                       self.norm.eps, chunk)
        else:
            # in place: LayerNorm's backward needs its input, not its output
            phi = self.norm(_pre_activation(a, c, table, src, dst, edge_type)).relu_()
            summed = torch.zeros_like(a).scatter_add(0, dst[:, None].expand_as(phi), phi)
        return self._residual(h, summed, torch.bincount(dst, minlength=h.shape[0]))

    def forward_fused(self, h: Tensor, groups: EdgeGroups) -> Tensor:
        """The optimised form with its per-edge part in the fused kernel: one (N, 2D) product gives both
        halves of W1, then one pass per receiver."""
        d = self.hidden
        w1 = self.w1.weight
        # rows of W1's receiver half, then its sender half: [a | c] = h [W1a ; W1b]^T + [b1 | 0]
        ac = F.linear(h, torch.cat([w1[:, :d], w1[:, d:]]), torch.cat([self.w1.bias, torch.zeros_like(self.w1.bias)]))
        table = self.type_bias.weight if self.type_bias is not None else None
        if torch.is_grad_enabled():
            summed = _FusedEdgePhiSum.apply(ac, table, self.norm.weight, self.norm.bias, groups, self.norm.eps)
        else:  # inference: nothing kept for a backward
            summed = edge_kernel.phi_sum_forward(ac, table, groups, self.norm.weight, self.norm.bias, self.norm.eps)
        return self._residual(h, summed, groups.in_degree())

    def _residual(self, h: Tensor, summed: Tensor, in_degree: Tensor) -> Tensor:
        """``h + (sum_j phi) W2``, W2's bias once per incoming edge (it sits inside the sum); the
        mean aggregation divides that sum by the in-degree."""
        return h + self._aggregate(F.linear(summed, self.w2.weight) + in_degree.to(h.dtype)[:, None] * self.w2.bias,
                                   in_degree)

    def _aggregate(self, summed_messages: Tensor, in_degree: Tensor) -> Tensor:
        """The messages' sum (eq. 1), or their mean over the in-edges (a node without any gets 0)."""
        if self.aggregation == "sum":
            return summed_messages
        return summed_messages / in_degree.clamp(min=1).to(summed_messages.dtype)[:, None]
