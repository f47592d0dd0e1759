"""``tofg-model diagnose``: a checkpoint's model, or a fresh one at its initialisation, diagnosed on
batches of a shard set, printed as tables and optionally written as JSON."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.table import Table

from tofg_data.shards.shard_set import DEFAULT_CACHE_MAX_BYTES, ShardSet
from tofg_data.tofg.factorised import materialiser
from tofg_model.checkpoint import bounded_model, check_shards, model_from_checkpoint, read_checkpoint
from tofg_model.data import TofgBatch, collate
from tofg_model.diagnostics.diagnose import Diagnosis, diagnose


def spread_batches(shard_set: ShardSet, split: str, samples: int, batch_size: int) -> list[TofgBatch]:
    """``samples`` samples spread evenly over ``split`` (consecutive samples are frames of one drive,
    nearly alike; a probe fitted on them alone would not generalise), in batches."""
    if split not in shard_set.splits or shard_set.__len__(split) == 0:
        raise ValueError(f"{shard_set.location} has no samples in split {split!r}")
    size = shard_set.__len__(split)
    indices = np.unique(np.linspace(0, size - 1, min(samples, size)).round().astype(int))
    materialise = materialiser(shard_set.manifest.config)
    rows = [shard_set.get(split, int(i), materialise) for i in indices]
    return [collate(rows[i:i + batch_size]) for i in range(0, len(rows), batch_size)]


def diagnose_shards(shards: str | Path, *, checkpoint: Path | None = None, model: str | None = None,
                    model_config: dict[str, Any] | None = None, seed: int = 0, split: str = "val",
                    fit_split: str = "train", samples: int = 200, fit_samples: int = 400, batch_size: int = 16,
                    heading_weight: float = 1.0, cache_dir: Path | None = None,
                    cache_max_bytes: int = DEFAULT_CACHE_MAX_BYTES) -> Diagnosis:
    """Diagnose a checkpoint's model, or ``model`` (with ``model_config``) initialised from
    ``seed``, on ``samples`` samples spread over ``split``; probes fitted on ``fit_samples`` spread
    over ``fit_split`` (0: no probes), gradients on its first batch."""
    if (checkpoint is None) == (model is None):
        raise ValueError("diagnose takes a checkpoint or a model name, not both or neither")
    with ShardSet.open(shards, cache_dir=cache_dir, cache_max_bytes=cache_max_bytes) as shard_set:
        if checkpoint is not None:
            saved = read_checkpoint(checkpoint)
            check_shards(saved, shard_set.location, shard_set.manifest)
            name, net = saved.model_name, model_from_checkpoint(saved)
            heading_weight = saved.train_config["heading_weight"]
        else:
            torch.manual_seed(seed)
            name, net = model, bounded_model(model, model_config)
        batches = spread_batches(shard_set, split, samples, batch_size)
        fit = spread_batches(shard_set, fit_split, fit_samples, batch_size) if fit_samples else []
        train_batch = fit[0] if fit else spread_batches(shard_set, fit_split, batch_size, batch_size)[0]
    return diagnose(name, net, batches, fit, train_batch, heading_weight)


def tables(d: Diagnosis) -> list[Table]:
    """The diagnosis as rich tables: norms, attention, dead units, gradients, probes, lights."""
    norms = Table("part", "mean row norm", "growth over its input", title=f"{d.model}: output norms ({d.samples} samples)")
    for part, value in d.part_norms.items():
        norms.add_row(part, f"{value:.3f}", f"{d.growth[part]:.2f}x" if part in d.growth else "")
    for quarter, value in d.degree_norms.items():
        norms.add_row(f"final nodes, {quarter}", f"{value:.3f}", "")
    out = [norms]
    if d.attention:
        attention = Table("head", "entropy / ln N (mean)", "(min)", "largest weight (mean)",
                          title="ego cross-attention")
        for h in d.attention:
            attention.add_row(str(h.head), f"{h.entropy_mean:.3f}", f"{h.entropy_min:.3f}", f"{h.max_weight_mean:.3f}")
        out.append(attention)
    relu = Table("ReLU call site", "units", "dead", "rows seen", title="dead units (never positive on any sample)")
    for site in d.relu:
        relu.add_row(site.name, str(site.units), f"{site.dead} ({site.dead_share:.1%})", f"{site.rows:,}")
    out.append(relu)
    if d.gradients:
        gradients = Table("part", "gradient norm", title="gradients on one training batch")
        for part, value in d.gradients.items():
            gradients.add_row(part, f"{value:.3g}")
        out.append(gradients)
    if d.probes:
        probes = Table("features", "R^2 on held-out samples", "spread across samples",
                       title="linear probes of the target's deviation from constant velocity")
        for key, value in d.probes.items():
            probes.add_row(key, f"{value:.3f}", f"{d.spread[key]:.3f}")
        out.append(probes)
    if d.lights:
        standing = d.lights[0].standing
        lights = Table("every lit light shown", "end point moved, mean (m)", "(max)",
                       "standing egos' predicted travel, as is -> shown (m)",
                       title=f"traffic lights: the same samples with one colour everywhere ({standing} egos standing)")
        for light in d.lights:
            lights.add_row(light.colour, f"{light.shift_m_mean:.3f}", f"{light.shift_m_max:.3f}",
                           f"{light.standing_travel_m_as_is:.2f} -> {light.standing_travel_m:.2f}" if standing else "")
        out.append(lights)
    return out
