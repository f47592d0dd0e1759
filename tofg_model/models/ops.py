"""Tensor ops the models share: softmax and mean over groups of rows (TOFG-GAT's cross-attention,
HiVT's attention, the diagnostics), the row sum every graph layer aggregates with, and the MLP of
TOFG-GAT's embedding and decoder."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def segment_softmax(logits: Tensor, segment: Tensor, num_segments: int) -> Tensor:
    """Softmax of ``logits`` (R, H) over the rows sharing a ``segment`` id (R,), per column.

    Shifted by the per-segment maximum (``scatter_reduce`` amax) for stability; the sums are
    ``index_add``. No dense (segments x rows) mask is formed."""
    columns = logits.shape[1]
    index = segment[:, None].expand(-1, columns)
    # the shift cancels in the ratio, so it needs no gradient
    peak = logits.new_full((num_segments, columns), float("-inf")).scatter_reduce(0, index, logits.detach(), "amax")
    weights = torch.exp(logits - peak[segment])
    total = logits.new_zeros((num_segments, columns)).index_add(0, segment, weights)
    return weights / total[segment]


def segment_mean(rows: Tensor, segment: Tensor, num_segments: int) -> Tensor:
    """The mean of the ``rows`` (R, D) sharing a ``segment`` id (R,), (num_segments, D); 0 for a
    segment without rows."""
    summed = rows.new_zeros((num_segments, rows.shape[1])).index_add(0, segment, rows)
    counts = torch.bincount(segment, minlength=num_segments).clamp(min=1).to(rows.dtype)
    return summed / counts[:, None]


def sum_rows(out: Tensor, index: Tensor, rows: Tensor) -> Tensor:
    """``out[index[e]] += rows[e]`` for every row e, in place (``out.index_add_(0, index, rows)``)."""
    return out.scatter_add_(0, index[:, None].expand_as(rows), rows)


def mlp(sizes: list[int], norm: bool = False) -> nn.Sequential:
    """Linear layers of these sizes with ReLU between them (none after the last), with ``norm`` a
    LayerNorm before each ReLU."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        if i:
            layers += [nn.LayerNorm(n_in), nn.ReLU()] if norm else [nn.ReLU()]
        layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)
