"""Evaluation: the imitation loss and the paper's ADE / FDE (m) and AHE / FHE (rad) of a model over
a whole split, every sample once, summed over DDP ranks; ``evaluate_checkpoint`` for a saved run
(refusing shards of another TOFG config), writing its result only where it is told."""

from __future__ import annotations

import errno
import math
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from rich.table import Table
from torch import nn
from torch.utils.data import DataLoader

from tofg_data.atomic_files import json_text, write_text_atomic
from tofg_data.shards.shard_set import DEFAULT_CACHE_MAX_BYTES, ShardSet
from tofg_model.checkpoint import check_shards, model_from_checkpoint, read_checkpoint
from tofg_model.data import ShardBatches, make_loader
from tofg_model.distributed import Dist, start, stop
from tofg_model.loss import imitation_loss
from tofg_model.models import REFERENCES, build_model
from tofg_model.metrics import (BEST_MODE_METRICS, METRICS, MetricTotals, best_mode_errors, most_confident,
                               trajectory_errors)

UNITS = {"ade": "m", "fde": "m", "ahe": "rad", "fhe": "rad", "min_ade": "m", "min_fde": "m"}


@dataclass(frozen=True)
class EvalResult:
    """Means over ``samples`` samples: ``loss`` (the imitation loss of the prediction), ``ade``,
    ``fde``, ``ahe``, ``fhe``; for a multi-mode model (one with ``forward_modes``, scored on its
    most confident proposal) also ``min_ade`` / ``min_fde`` over its proposals, else NaN."""

    split: str
    samples: int
    loss: float
    ade: float
    fde: float
    ahe: float
    fhe: float
    min_ade: float = math.nan
    min_fde: float = math.nan

    def to_dict(self) -> dict[str, float | int | str]:
        return asdict(self)


def run_evaluation(model: nn.Module, loader: DataLoader, dist: Dist, split: str,
                   heading_weight: float = 1.0) -> EvalResult:
    """Evaluate ``model`` (not DDP-wrapped) on this rank's batches of ``loader``; every rank gets the
    totals over all ranks (each rank must call it)."""
    model.eval()
    multi_mode = hasattr(model, "forward_modes")
    totals, best_modes = MetricTotals(), MetricTotals(BEST_MODE_METRICS)
    loss_sum = torch.zeros(1, dtype=torch.float64)
    with torch.inference_mode():
        for batch in loader:
            batch = batch.to(dist.device)
            if multi_mode:
                modes, logits = model.forward_modes(batch)
                pred = most_confident(modes, logits)
                best_modes.add(best_mode_errors(modes, batch.target))
            else:
                pred = model(batch)
            loss_sum += imitation_loss(pred, batch.target, heading_weight).double().cpu() * batch.num_samples
            totals.add(trajectory_errors(pred, batch.target))
    reduced = dist.sum(torch.cat([totals.state(), best_modes.state(), loss_sum]))
    width = 1 + len(METRICS)
    totals = MetricTotals.from_state(reduced[:width])
    samples = totals.count
    loss = reduced[-1].item() / samples if samples else float("nan")
    best = MetricTotals.from_state(reduced[width:-1], BEST_MODE_METRICS).means() if multi_mode else {}
    return EvalResult(split=split, samples=samples, loss=loss, **totals.means(), **best)


def evaluate_checkpoint(checkpoint_path: Path, shards: str | Path, split: str = "test", *, device: str = "auto",
                        batch_size: int | None = None, workers: int = 0, cache_dir: Path | None = None,
                        cache_max_bytes: int = DEFAULT_CACHE_MAX_BYTES, dist: Dist | None = None,
                        out: Path | None = None) -> EvalResult:
    """Evaluate a saved checkpoint on ``split`` of ``shards``; with ``out``, write the result (plus
    what was evaluated) there as JSON, after checking that it can be written before evaluating
    (nothing is ever written beside the checkpoint unasked: it may be someone else's folder).
    Refuses, naming the differing fields, shards built with another TOFG config. ``batch_size``
    defaults to the training one. ``cache_dir``, ``cache_max_bytes``: as in ``ShardSet.open``.
    Under ``torchrun`` pass the run's ``dist`` (every rank calls it; rank 0 writes)."""
    own = dist is None
    if out is not None:
        check_writable(Path(out))
    dist = start(device) if own else dist
    try:
        checkpoint = read_checkpoint(checkpoint_path)
        with ShardSet.open(shards, cache_dir=cache_dir, cache_max_bytes=cache_max_bytes) as shard_set:
            check_shards(checkpoint, shard_set.location, shard_set.manifest)
            require_samples(shard_set, split)
            train_config = checkpoint.train_config
            model = model_from_checkpoint(checkpoint).to(dist.device)
            batch_size = train_config["batch_size"] if batch_size is None else batch_size
            data = ShardBatches(shard_set, split, batch_size=batch_size, shuffle=False, rank=dist.rank,
                                world_size=dist.world_size, num_workers=workers)
            result = run_evaluation(model, make_loader(data, pin_memory=dist.device.type == "cuda"), dist, split,
                                    train_config["heading_weight"])
        if dist.is_main and out is not None:
            record = {**result.to_dict(), "checkpoint": str(checkpoint_path), "shards": shard_set.location,
                      "model": checkpoint.model_name, "epoch": checkpoint.progress["epoch"],
                      "config_hash": shard_set.manifest.config_hash}
            write_text_atomic(Path(out), json_text(record, indent=2, sort_keys=True) + "\n")
        return result
    finally:
        if own:
            stop(dist)


def evaluate_reference(name: str, shards: str | Path, split: str = "test", *, device: str = "auto",
                       batch_size: int = 16, workers: int = 0, cache_dir: Path | None = None,
                       cache_max_bytes: int = DEFAULT_CACHE_MAX_BYTES) -> EvalResult:
    """Evaluate the reference predictor ``name`` (``tofg_model.models.REFERENCES``) on ``split``."""
    if name not in REFERENCES:
        raise ValueError(f"unknown reference predictor {name!r}; choose one of {', '.join(REFERENCES)}")
    dist = start(device)
    try:
        with ShardSet.open(shards, cache_dir=cache_dir, cache_max_bytes=cache_max_bytes) as shard_set:
            require_samples(shard_set, split)
            data = ShardBatches(shard_set, split, batch_size=batch_size, shuffle=False, num_workers=workers)
            return run_evaluation(build_model(name).to(dist.device), make_loader(data), dist, split)
    finally:
        stop(dist)


def check_writable(path: Path) -> None:
    """Refuse (``OSError`` naming it) an output file whose folder is missing or cannot take a new
    file, or that is a folder: found by creating and removing a file there, which also catches a
    read-only mount (a permission check alone does not, for root)."""
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder; name the JSON file to write", str(path))
    folder = path.parent
    if not folder.is_dir():
        raise FileNotFoundError(errno.ENOENT, "no such folder to write the result into", str(folder))
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.probe-")
    except OSError as exc:
        raise type(exc)(exc.errno, f"cannot write the result there ({exc.strerror})", str(folder)) from None
    os.close(fd)
    os.unlink(probe)


def require_samples(shard_set: ShardSet, split: str) -> None:
    """Refuse a split that is missing or holds no sample (its means would be NaN)."""
    if split not in shard_set.splits or shard_set.__len__(split) == 0:
        raise ValueError(f"{shard_set.location} has no samples in a {split!r} split (splits: "
                         f"{', '.join(shard_set.splits)})")


def metrics_table(result: EvalResult, title: str) -> Table:
    """A table of the four metrics, the loss and the sample count."""
    table = Table(title=title, min_width=len(title))
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for name in METRICS + BEST_MODE_METRICS:
        if not math.isnan(getattr(result, name)):
            table.add_row(name.replace("_", "").upper().replace("MIN", "min"), f"{getattr(result, name):.4f}",
                          UNITS[name])
    table.add_row("loss", f"{result.loss:.4f}", "")
    table.add_row("samples", str(result.samples), "")
    return table
