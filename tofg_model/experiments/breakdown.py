"""Where a model wins and where it loses: per-sample ADE and FDE of several models on one split,
grouped by what the ego does in the sample (``tofg-model breakdown``).

Every sample falls in one group of each axis, read from its own tensors (ego frame at t0):
- **lateral**: ``lane change`` (the scenario's kind, or, for other kinds, the target ending more
  than ``LATERAL_M`` to either side: a lane change or a turn) or ``keeps its lane``;
- **motion at t0**: ``standing`` (ego speed below ``STANDING_MPS``) or ``moving``;
- **future speed**: of a moving ego, ``stops`` (its last future step is slower than
  ``STANDING_MPS``), ``slows down`` / ``speeds up`` (the mean future speed below 0.8 or above 1.2
  of the speed at t0) or ``steady``; of a standing ego, ``departs`` (its last future step is at
  least ``STANDING_MPS``) or ``stays``. A planner that cannot tell the two apart never starts
  from a stop in closed loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from itertools import islice

import numpy as np
import torch
from torch import nn

from tofg_data.mining.departures import DepartureConfig
from tofg_data.shards.shard_set import ShardSet
from tofg_data.tofg.factorised import materialiser
from tofg_data.tofg.sample import decode_provenance
from tofg_model.data.batch import collate
from tofg_model.metrics import most_confident, trajectory_errors
from tofg_model.models.kinematic import FUTURE_STEP_S, ego_state

LATERAL_M = 2.0
STANDING_MPS = DepartureConfig().standing_mps  # a stop's speed, as tofg-data mine --kind departure finds them
AXES = ("lateral", "motion at t0", "future speed")


@dataclass(frozen=True)
class Group:
    """One group's samples and each model's mean errors on them."""

    axis: str
    name: str
    samples: int
    ade: dict[str, float]  # model label -> mean ADE (m)
    fde: dict[str, float]


def sample_groups(target: np.ndarray, speed_mps: np.ndarray, kinds: list[str]) -> dict[str, np.ndarray]:
    """The group of each sample on each axis, (B,) string arrays, from the targets (B, steps, 3),
    the ego speeds at t0 (B,) and the scenario kinds."""
    lane_change = np.array([k == "lane-change" for k in kinds]) | (np.abs(target[:, -1, 1]) > LATERAL_M)
    steps = np.diff(np.concatenate([np.zeros_like(target[:, :1, :2]), target[:, :, :2]], 1), axis=1)
    future_speed = np.linalg.norm(steps, axis=-1) / FUTURE_STEP_S  # (B, steps)
    moving = speed_mps >= STANDING_MPS
    ratio = future_speed.mean(1) / np.maximum(speed_mps, 1e-6)
    ends_moving = future_speed[:, -1] >= STANDING_MPS
    future = np.where(~ends_moving, "stops",
                      np.where(ratio < 0.8, "slows down", np.where(ratio > 1.2, "speeds up", "steady")))
    return {"lateral": np.where(lane_change, "lane change", "keeps its lane"),
            "motion at t0": np.where(moving, "moving", "standing"),
            "future speed": np.where(moving, future, np.where(ends_moving, "departs", "stays"))}


def _predict(model: nn.Module, batch) -> torch.Tensor:
    if hasattr(model, "forward_modes"):
        modes, logits = model.forward_modes(batch)
        return most_confident(modes, logits)
    return model(batch)


def breakdown(models: Mapping[str, nn.Module], shard_set: ShardSet, split: str = "test",
              batch_size: int = 16) -> list[Group]:
    """Each model's mean ADE / FDE per group of every axis on ``split`` of the open ``shard_set``
    (every sample once, streamed a batch at a time)."""
    if split not in shard_set.splits or shard_set.__len__(split) == 0:
        raise ValueError(f"{shard_set.location} has no samples in split {split!r}")
    errors: dict[str, dict[str, list[np.ndarray]]] = {label: {"ade": [], "fde": []} for label in models}
    targets, speeds, kinds = [], [], []
    for model in models.values():
        model.eval()
    samples = iter(shard_set.samples(split, transform=materialiser(shard_set.manifest.config)))
    with torch.inference_mode():
        while chunk := list(islice(samples, batch_size)):
            batch = collate(chunk)
            kinds += [decode_provenance(s["provenance"]).get("kind", "") for s in chunk]
            targets.append(batch.target.double().numpy())
            speeds.append(torch.linalg.vector_norm(ego_state(batch)[2], dim=-1).double().numpy())
            for label, model in models.items():
                e = trajectory_errors(_predict(model, batch), batch.target)
                errors[label]["ade"].append(e["ade"].double().numpy())
                errors[label]["fde"].append(e["fde"].double().numpy())
    groups = sample_groups(np.concatenate(targets), np.concatenate(speeds), kinds)
    flat = {label: {k: np.concatenate(v) for k, v in e.items()} for label, e in errors.items()}
    out = []
    for axis in AXES:
        for name in sorted(set(groups[axis])):
            mask = groups[axis] == name
            out.append(Group(axis, name, int(mask.sum()), {m: float(flat[m]["ade"][mask].mean()) for m in models},
                             {m: float(flat[m]["fde"][mask].mean()) for m in models}))
    return out


def markdown(groups: list[Group], labels: list[str]) -> list[str]:
    """The groups as a table: one row per group, ADE / FDE per model, the best ADE in bold."""
    lines = ["| axis | group | samples | " + " | ".join(f"{m} ADE / FDE (m)" for m in labels) + " |",
             "|---" * (len(labels) + 3) + "|"]
    for g in groups:
        best = min(g.ade.values())
        cells = [(f"**{g.ade[m]:.3f}**" if g.ade[m] == best else f"{g.ade[m]:.3f}") + f" / {g.fde[m]:.3f}"
                 for m in labels]
        lines.append(f"| {g.axis} | {g.name} | {g.samples} | " + " | ".join(cells) + " |")
    return lines
