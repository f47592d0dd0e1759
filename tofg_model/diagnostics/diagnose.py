"""``diagnose``: the first questions about a model that does not learn, answered on real batches.

- **Norms**: the mean row norm of each part's output (for TOFG-GAT: the embedding MLP, then each
  graph layer), and each graph layer's growth over its input; for TOFG-GAT also the final node
  norm in the lowest and highest quarter of in-degree.
- **Attention** (TOFG-GAT): per head, the entropy of the ego's cross-attention over each sample's
  nodes divided by ln(N) (1: uniform, 0: one node), and the largest single weight.
- **Dead units**: per ReLU call site, the share of units never positive on any evaluated sample.
- **Gradients**: the gradient norm of each top-level part on one training batch.
- **Probes**: how much of the target's deviation from constant velocity (x, y over the future
  steps) a ridge regression explains on held-out samples from: the ego's ``agent_history`` (what
  the baselines read), the ego's TOFG nodes (current frame; every frame), TOFG-GAT's ego
  embedding after each stage, and what the model's decoder reads.
- **Lights**: how far the predicted end point moves when every lit traffic light is shown green,
  or red (``lights.py``), over all samples and for the egos standing at t0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import Tensor, nn

from tofg_model.data.batch import TofgBatch, ego_track_features
from tofg_model.diagnostics.activations import ActivationRecorder, ReluSite
from tofg_model.diagnostics.lights import LightSensitivity, light_sensitivity
from tofg_model.diagnostics.probes import probe_r2
from tofg_model.models.prior import history_prior
from tofg_model.models.ops import segment_mean
from tofg_model.models.tofg_gat import ego_frame_rows
from tofg_model.training.objective import TrainingObjective

# the module each model's trajectory head reads from (its input is "what the decoder reads")
HEAD_MODULE = {"tofg-gat": "decoder", "lanegcn": "head", "lanegcn-a2a-first": "head", "hivt": "decoder_in",
               "mmtransformer": "regression"}


@dataclass(frozen=True)
class HeadAttention:
    """One head of the ego's cross-attention over the evaluated samples."""

    head: int
    entropy_mean: float  # entropy / ln(N), mean over samples
    entropy_min: float
    max_weight_mean: float  # the largest weight of a sample, mean over samples


@dataclass(frozen=True)
class Diagnosis:
    model: str
    samples: int
    part_norms: dict[str, float]
    growth: dict[str, float]  # graph layer -> its output norm over its input norm
    degree_norms: dict[str, float]  # lowest / highest in-degree quarter -> final node norm
    attention: list[HeadAttention]
    relu: list[ReluSite]
    gradients: dict[str, float]
    probes: dict[str, float] = field(default_factory=dict)
    # per probed feature set: the mean distance of a sample's features from their mean over the
    # samples, over the features' mean norm (near 0: every sample looks the same, a collapse)
    spread: dict[str, float] = field(default_factory=dict)
    lights: list[LightSensitivity] = field(default_factory=list)

    def to_dict(self) -> dict:
        """Plain JSON-ready values."""
        return {"model": self.model, "samples": self.samples, "part_norms": self.part_norms, "growth": self.growth,
                "degree_norms": self.degree_norms,
                "attention": [vars(h) for h in self.attention],
                "relu": [{**vars(s), "dead_share": s.dead_share} for s in self.relu],
                "gradients": self.gradients, "probes": self.probes, "spread": self.spread,
                "lights": [vars(light) for light in self.lights]}


def visible_model(name: str, model: nn.Module) -> nn.Module:
    """``model``, or for TOFG-GAT the same weights in the torch form of the graph layer, whose ReLUs
    the recorder can see (the forms compute the same function)."""
    if name != "tofg-gat":
        return model
    from tofg_model.models.tofg_gat import TofgGat

    twin = TofgGat(replace(model.config, edge_kernel="torch"))
    twin.load_state_dict(model.state_dict())
    return twin


def _deviation(batch: TofgBatch, steps: int) -> Tensor:
    """The target's x, y minus constant velocity's, (B, steps * 2)."""
    return (batch.target[..., :2] - history_prior(batch, steps)[..., :2]).flatten(1)


def _ego_nodes_every_frame(batch: TofgBatch, frames: int) -> Tensor:
    """Per sample, the mean raw features of the nodes the ego occupies in each frame, oldest first,
    concatenated (B, frames * features)."""
    rows, slot = ego_frame_rows(batch, frames)
    return segment_mean(batch.x.index_select(0, rows), slot, batch.num_samples * frames).view(batch.num_samples, -1)


class _Features:
    """The probe features of each batch, gathered by hooks during one forward pass."""

    def __init__(self, name: str, model: nn.Module) -> None:
        self.name, self.model = name, model
        self.rows: dict[str, list[Tensor]] = {}
        self._batch: TofgBatch | None = None
        self.last_nodes: Tensor | None = None
        self._handles = []
        head = getattr(model, HEAD_MODULE.get(name, ""), None)
        if head is not None:
            self._handles.append(head.register_forward_hook(self._head))
        if name == "tofg-gat":
            stages = [("embed", model.embed)] + [(f"graph.{i}", layer) for i, layer in enumerate(model.graph)]
            for stage, module in stages:
                self._handles.append(module.register_forward_hook(self._ego(stage)))

    def _add(self, key: str, value: Tensor) -> None:
        self.rows.setdefault(key, []).append(value.detach().double().cpu())

    def _head(self, module: nn.Module, args: tuple, out: Tensor) -> None:
        value = args[0]
        if value.shape[0] == self._batch.num_samples:
            self._add("decoder input", value.flatten(1))

    def _ego(self, stage: str):
        def hook(module: nn.Module, args: tuple, out: Tensor) -> None:
            batch = self._batch
            self.last_nodes = out.detach()  # the last stage's: the node embeddings the attention reads
            h_ego = segment_mean(out.index_select(0, batch.ego_nodes), batch.ego_batch, batch.num_samples)
            self._add(f"h_ego after {stage}", h_ego)
        return hook

    def batch(self, batch: TofgBatch, steps: int) -> None:
        """Record the model-free features of ``batch``; the hooks add the rest during its forward."""
        self._batch = batch
        self._add("target deviation", _deviation(batch, steps))
        self._add("ego agent_history", ego_track_features(batch))
        if self.name == "tofg-gat":
            self._add("ego TOFG nodes, current frame",
                      segment_mean(batch.x.index_select(0, batch.ego_nodes), batch.ego_batch, batch.num_samples))
            self._add("ego TOFG nodes, every frame", _ego_nodes_every_frame(batch, self.model.config.history_frames))

    def remove(self) -> None:
        for handle in self._handles:
            handle.remove()

    def stacked(self) -> dict[str, np.ndarray]:
        return {key: torch.cat(values).numpy() for key, values in self.rows.items()}


def _head_attention(weights: Tensor, batch: TofgBatch) -> list[Tensor]:
    """Per head: entropy / ln(N) per sample (B,), and the largest weight per sample (B,)."""
    samples = batch.num_samples
    counts = torch.bincount(batch.batch, minlength=samples).to(weights.dtype)
    plogp = torch.where(weights > 0, weights * weights.clamp(min=1e-30).log(), torch.zeros_like(weights))
    entropy = -weights.new_zeros((samples, weights.shape[1])).index_add(0, batch.batch, plogp)
    normalised = entropy / counts.clamp(min=2).log()[:, None]
    peak = weights.new_full((samples, weights.shape[1]), 0.0).scatter_reduce(
        0, batch.batch[:, None].expand_as(weights), weights, "amax")
    return [normalised, peak]


def _gradient_norms(model: nn.Module, batch: TofgBatch, heading_weight: float) -> dict[str, float]:
    model.train()
    model.zero_grad(set_to_none=True)
    TrainingObjective(model, heading_weight)(batch).backward()
    squares: dict[str, float] = {}
    for name, p in model.named_parameters():
        if p.grad is not None:
            top = name.split(".")[0]
            squares[top] = squares.get(top, 0.0) + float(p.grad.double().pow(2).sum())
    model.zero_grad(set_to_none=True)
    return {part: math.sqrt(s) for part, s in squares.items()}


def diagnose(name: str, model: nn.Module, batches: Sequence[TofgBatch], fit_batches: Sequence[TofgBatch] = (),
             train_batch: TofgBatch | None = None, heading_weight: float = 1.0, future_steps: int = 12) -> Diagnosis:
    """Diagnose ``model`` (registered as ``name``) on ``batches`` (norms, attention, dead units,
    probe scores, lights); probes are fitted on ``fit_batches`` (none: no probes); gradients on
    ``train_batch``."""
    model = visible_model(name, model)
    model.eval()
    features = _Features(name, model)
    entropy_parts: list[list[Tensor]] = []
    degree_rows: list[Tensor] = []
    samples = 0
    try:
        with torch.no_grad():
            for batch in fit_batches:
                features.batch(batch, future_steps)
                model(batch)
            fit = features.stacked()
            features.rows.clear()
            with ActivationRecorder(model) as recorder:
                for batch in batches:
                    features.batch(batch, future_steps)
                    samples += batch.num_samples
                    if name == "tofg-gat":
                        _, weights = model.attend(batch)
                        entropy_parts.append(_head_attention(weights, batch))
                        h = features.last_nodes
                        degree = torch.bincount(batch.edge_index[1], minlength=len(h)).double()
                        degree_rows.append(torch.stack([degree, torch.linalg.vector_norm(h.double(), dim=1)], 1))
                    else:
                        model(batch)
    finally:
        features.remove()
    test = features.stacked()
    norms = recorder.part_norms()
    names = list(norms)
    growth = {part: norms[part] / norms[names[i - 1]] for i, part in enumerate(names)
              if part.startswith("graph.") and i > 0 and norms[names[i - 1]] > 0}
    attention, degree_norms = [], {}
    if entropy_parts:
        entropy = torch.cat([e for e, _ in entropy_parts])
        peak = torch.cat([p for _, p in entropy_parts])
        attention = [HeadAttention(h, float(entropy[:, h].mean()), float(entropy[:, h].min()), float(peak[:, h].mean()))
                     for h in range(entropy.shape[1])]
        rows = torch.cat(degree_rows)
        low, high = torch.quantile(rows[:, 0], torch.tensor([0.25, 0.75], dtype=torch.float64))
        degree_norms = {"lowest quarter of in-degree": float(rows[rows[:, 0] <= low, 1].mean()),
                        "highest quarter of in-degree": float(rows[rows[:, 0] >= high, 1].mean())}
    probes, spread = {}, {}
    if fit:
        target_fit, target_test = fit.pop("target deviation"), test.pop("target deviation")
        probes = {key: probe_r2(fit[key], target_fit, test[key], target_test) for key in fit if key in test}
        spread = {key: _spread(test[key]) for key in probes}
    lights = light_sensitivity(model, batches)
    gradients = _gradient_norms(model, train_batch, heading_weight) if train_batch is not None else {}
    return Diagnosis(name, samples, norms, growth, degree_norms, attention, recorder.relu_sites(), gradients, probes,
                     spread, lights)


def _spread(rows: np.ndarray) -> float:
    norm = float(np.linalg.norm(rows, axis=1).mean())
    return float(np.linalg.norm(rows - rows.mean(0), axis=1).mean()) / norm if norm > 0 else 0.0
