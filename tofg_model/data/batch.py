"""Many samples as one disjoint graph: node tensors concatenated, edge indices offset by the nodes
before them, and a vector naming each node's sample (the PyG / LaneGCN way of batching graphs).

Samples come in materialised (``tofg_data.tofg.factorised.materialise``), as numpy arrays."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch


@dataclass
class TofgBatch:
    """``B`` samples. Graph indices are global (into the concatenated rows); ``*_batch`` vectors
    give the sample of each row."""

    x: torch.Tensor  # (sum N_b, 16) float32 node features (T frames of each sample)
    edge_index: torch.Tensor  # (2, sum E_b) int64, src -> dst
    edge_type: torch.Tensor  # (sum E_b,) int64 EdgeType
    batch: torch.Tensor  # (sum N_b,) int64 sample of each node
    ego_nodes: torch.Tensor  # (sum K_b,) int64 the ego's nodes at the current frame
    ego_batch: torch.Tensor  # (sum K_b,) int64
    target: torch.Tensor  # (B, 12, 3) x, y, yaw in each sample's ego frame
    agent_history: torch.Tensor  # (sum A_b, T, 7), ego first in each sample
    agent_valid: torch.Tensor  # (sum A_b, T) bool
    agent_batch: torch.Tensor  # (sum A_b,) int64
    lane_features: torch.Tensor  # (sum L_b, 10) coarse lane graph nodes
    lane_edge_index: torch.Tensor  # (2, sum El_b) int64
    lane_edge_type: torch.Tensor  # (sum El_b,) int64
    lane_batch: torch.Tensor  # (sum L_b,) int64
    lane_ids: torch.Tensor  # (sum L_b,) int64 map lane of each coarse node (polylines)

    @property
    def num_samples(self) -> int:
        return int(self.target.shape[0])

    def to(self, device: torch.device | str) -> TofgBatch:
        return TofgBatch(**{f.name: getattr(self, f.name).to(device, non_blocking=True) for f in fields(self)})

    def pin_memory(self) -> TofgBatch:
        return TofgBatch(**{f.name: getattr(self, f.name).pin_memory() for f in fields(self)})


def first_rows(batch_vector: torch.Tensor, num_samples: int) -> torch.Tensor:
    """The index of each sample's first row (the ego's, for agent rows), (B,), from a sorted
    ``*_batch`` vector."""
    counts = torch.bincount(batch_vector, minlength=num_samples)
    return torch.cumsum(counts, 0) - counts


def ego_track_features(batch: TofgBatch, scale: torch.Tensor | None = None) -> torch.Tensor:
    """The ego's ``agent_history`` rows (each sample's first agent), each feature times ``scale``
    (None: as stored), zero where not valid, followed by the valid flags: (B, T * (features + 1))."""
    rows = first_rows(batch.agent_batch, batch.num_samples)
    history = batch.agent_history.index_select(0, rows)
    valid = batch.agent_valid.index_select(0, rows).to(history.dtype)
    if scale is not None:
        history = history * scale
    return torch.cat([(history * valid[..., None]).flatten(1), valid], 1)


def collate(samples: Sequence[dict[str, np.ndarray]]) -> TofgBatch:
    """One batch from materialised samples (keys of ``tofg_data.tofg.sample.TENSORS``)."""
    if not samples:
        raise ValueError("cannot batch zero samples")

    def cat(name: str, axis: int = 0) -> np.ndarray:
        return np.concatenate([s[name] for s in samples], axis=axis)

    def offsets(name: str) -> np.ndarray:
        sizes = np.array([len(s[name]) for s in samples], dtype=np.int64)
        return np.concatenate([[0], np.cumsum(sizes)[:-1]])

    def owners(name: str) -> torch.Tensor:
        sizes = [len(s[name]) for s in samples]
        return torch.from_numpy(np.repeat(np.arange(len(samples), dtype=np.int64), sizes))

    node_off, lane_off = offsets("node_features"), offsets("lane_features")
    edges = np.concatenate([s["edge_index"].astype(np.int64) + o for s, o in zip(samples, node_off)], axis=1)
    lane_edges = np.concatenate([s["lane_edge_index"].astype(np.int64) + o for s, o in zip(samples, lane_off)], axis=1)
    ego = np.concatenate([s["ego_nodes"].astype(np.int64) + o for s, o in zip(samples, node_off)])
    return TofgBatch(
        x=torch.from_numpy(cat("node_features")), edge_index=torch.from_numpy(edges),
        edge_type=torch.from_numpy(cat("edge_type").astype(np.int64)), batch=owners("node_features"),
        ego_nodes=torch.from_numpy(ego), ego_batch=owners("ego_nodes"),
        target=torch.from_numpy(np.stack([s["target"] for s in samples])),
        agent_history=torch.from_numpy(cat("agent_history")), agent_valid=torch.from_numpy(cat("agent_valid")),
        agent_batch=owners("agent_history"), lane_features=torch.from_numpy(cat("lane_features")),
        lane_edge_index=torch.from_numpy(lane_edges),
        lane_edge_type=torch.from_numpy(cat("lane_edge_type").astype(np.int64)), lane_batch=owners("lane_features"),
        lane_ids=torch.from_numpy(cat("lane_ids")),
    )
