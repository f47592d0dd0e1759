"""Training on TOFG shards: the paper's protocol by default (Adam, 60 epochs, lr 1e-5, batch 3, the
best-validation checkpoint used for test), one process or DDP under ``torchrun``, resumable from an
interruption at any step.

A run folder ``runs/NAME`` holds:
- ``last.pt``: written after every epoch and when the run is interrupted (SIGINT / SIGTERM: the
  step in progress finishes first; a second Ctrl-C stops at once), ``--resume`` continues from it;
- ``best.pt``: the epoch with the lowest validation loss so far;
- ``metrics.jsonl``: one line per epoch: ``epoch`` (from 1), ``train_loss`` (mean over the epoch's
  samples, all ranks), ``val_loss``, ``val_ade`` / ``val_fde`` (m), ``val_ahe`` / ``val_fhe``
  (rad), ``train_samples``, ``val_samples``, ``seconds`` (of training, validation left out) and
  ``samples_per_s`` (training samples per second, all ranks); ``loss.png``: its curves, drawn
  when the run ends;
- ``eval-test.json``: ``best.pt`` on the test split, when the shard set has one.

DDP: ``torchrun --nproc_per_node N --no-python tofg-model train ...`` runs the command on N ranks.
Each rank reads its own shards (``tofg_model.data``); ``--batch-size`` is per rank; every rank runs
the same number of steps per epoch (the smallest over ranks); rank 0 writes all files.

Reproducibility: the model is initialised from ``seed``; each step seeds torch from (seed, epoch,
step, rank); the data order is a function of (seed, epoch, rank, worker). So a run resumed
mid-epoch continues exactly as the uninterrupted run would have (bit for bit on a CPU).
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from torch.nn.parallel import DistributedDataParallel

from tofg_data.atomic_files import atomic_output, json_text, write_text_atomic
from tofg_data.configs import field_values, to_plain_dict
from tofg_data.output_folders import claim_folder
from tofg_data.shards.shard_set import DEFAULT_CACHE_MAX_BYTES, ShardSet
from tofg_data.tofg.factorised import training_problems
from tofg_model.setting_ranges import SETTING_RANGES, out_of_range
from tofg_model.checkpoint import (Checkpoint, bounded_model, check_model, check_shards, data_identity, load_weights,
                                   read_checkpoint, save_checkpoint)
from tofg_model.data import ShardBatches, make_loader
from tofg_model.distributed import Dist, start, stop
from tofg_model.evaluate import EvalResult, evaluate_checkpoint, metrics_table, run_evaluation
from tofg_model.metrics import METRICS
from tofg_model.models import MODELS
from tofg_model.training.objective import TrainingObjective
from tofg_model.pictures import MISSING, pyplot
from tofg_model.training.schedule import SCHEDULES, learning_rate

LAST, BEST, METRICS_FILE, PLOT = "last.pt", "best.pt", "metrics.jsonl", "loss.png"
# the values of a metrics.jsonl line besides its epoch that are read back (the curves, compare's tables)
METRIC_NUMBERS = ("train_loss", "val_loss", "val_ade", "val_fde", "seconds")
# what a resumed run may change (when it stops): the rest fix its model, data order and steps
RESUMABLE = ("epochs", "patience")


# the Python types that each annotation of TrainConfig admits (ints are floats too)
_FIELD_TYPES: dict[str, type | tuple[type, ...]] = {"str": str, "int": int, "float": (int, float),
                                                    "dict[str, Any]": dict}


@dataclass(frozen=True)
class TrainConfig:
    """One training run. Defaults are the paper's protocol (section IV); ``batch_size`` is per rank.
    ``workers`` (DataLoader workers per rank) and ``buffer_size`` are part of the data order."""

    model: str = "tofg-gat"
    model_config: dict[str, Any] = field(default_factory=dict)  # overrides of the model's defaults
    epochs: int = 60
    # early stopping: the run ends when the validation loss has not improved for this many epochs
    # (epochs is then the cap); 0 runs every epoch, the paper's protocol
    patience: int = 0
    lr: float = 1e-5
    batch_size: int = 3
    seed: int = 0
    heading_weight: float = 1.0
    # the learning rate per step (schedule.py): "constant" (the paper's), "cosine" decay to 0 over
    # the run or "plateau" (halved at each epoch that does not improve the validation loss), after a
    # linear warm-up of warmup_steps; grad_clip_norm 0 clips nothing
    schedule: str = "constant"
    warmup_steps: int = 0
    grad_clip_norm: float = 0.0
    workers: int = 2
    buffer_size: int = 256
    train_split: str = "train"
    val_split: str = "val"
    test_split: str = "test"

    def __post_init__(self) -> None:
        for f in fields(self):  # a resumed run's settings come from a checkpoint: untrusted
            value = getattr(self, f.name)
            if not isinstance(value, _FIELD_TYPES[f.type]) or isinstance(value, bool):
                raise ValueError(f"training setting {f.name} is {value!r}, not {f.type}")
        if self.model not in MODELS:
            raise ValueError(f"unknown model {self.model!r}; choose one of {', '.join(sorted(MODELS))}")
        for name in SETTING_RANGES:
            if why := out_of_range(name, getattr(self, name)):
                raise ValueError(f"training setting {name} {why}")
        try:  # before any shard is opened: a model config that cannot be built is refused at once
            check_model(self.model, self.model_config)
        except ValueError as exc:
            raise ValueError(f"training setting model_config: {exc}") from None
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {', '.join(SCHEDULES)}, got {self.schedule!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values."""
        return to_plain_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """The inverse of ``to_dict``; unknown keys are refused."""
        return cls(**field_values(cls, data, unknown="unknown training settings"))


@dataclass(frozen=True)
class TrainResult:
    out: Path
    epochs: int  # epochs finished
    best_epoch: int
    best_val_loss: float
    test: EvalResult | None  # best.pt on the test split, if the shards have one


class TrainingInterrupted(Exception):
    """The run stopped on a signal after saving ``last.pt``; ``--resume`` continues it.
    ``exit_code``: 128 + the signal, the shell's convention (130 for Ctrl-C, 143 for SIGTERM, what a
    batch scheduler sends); a rank stopped because another rank was signalled says 130."""

    def __init__(self, path: Path, epoch: int, batches_done: int, signum: int = signal.SIGINT) -> None:
        # where the run stopped, for a caller that says itself how to continue (compare reruns)
        self.progress = f"interrupted in epoch {epoch + 1} after {batches_done} batches; saved {path}"
        super().__init__(f"{self.progress}; continue with --resume")
        self.path, self.epoch, self.batches_done = path, epoch, batches_done
        self.exit_code = 128 + int(signum)


def run_config(out: Path, options: Mapping[str, Any], resume: bool) -> TrainConfig:
    """The config of a run: a new one from the defaults and ``options``; a resumed one from its
    ``last.pt`` with ``options`` applied (``train`` refuses changes other than ``RESUMABLE``)."""
    if not resume:
        return TrainConfig.from_dict(options)
    saved = read_checkpoint(Path(out) / LAST).train_config
    return TrainConfig.from_dict({**saved, **options})


def step_seed(seed: int, epoch: int, step: int, rank: int) -> int:
    """The torch seed of one training step: a function of where the step is, not of the past."""
    return int(np.random.SeedSequence([seed, epoch, step, rank]).generate_state(1, np.uint64)[0] >> np.uint64(1))


class StopRequests:
    """SIGINT / SIGTERM set ``requested``: the loop stops at the next step boundary. A second SIGINT
    (Ctrl-C twice) raises KeyboardInterrupt at once; SIGTERM never does, since torchrun sends it to
    every rank right after a Ctrl-C reached them. Handlers are installed in the ``with`` block (in
    the main thread; elsewhere signals cannot be caught)."""

    def __init__(self) -> None:
        self.requested = False
        self.signum = signal.SIGINT  # the first signal that asked to stop (SIGINT if none did here)
        self._interrupted = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if signum == signal.SIGINT:
            if self._interrupted:
                raise KeyboardInterrupt
            self._interrupted = True
        if not self.requested:
            self.signum = signum
        self.requested = True

    def __enter__(self) -> StopRequests:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def train(shards: str | Path, out: Path, config: TrainConfig | None = None, *, resume: bool = False,
          device: str = "auto", cache_dir: Path | None = None, cache_max_bytes: int = DEFAULT_CACHE_MAX_BYTES,
          console: Console | None = None) -> TrainResult:
    """Train ``config`` on ``shards`` into the run folder ``out`` (see the module docstring), or with
    ``resume`` continue the run there. Under ``torchrun`` every rank calls it. ``console``: where
    rank 0 shows progress and the final table (None: silent). ``cache_dir``, ``cache_max_bytes``: as in
    ``ShardSet.open``."""
    out = Path(out)
    dist = start(device)
    console = console if dist.is_main else None
    try:
        with StopRequests() as stops:
            return _train(shards, out, config, resume, dist, cache_dir, cache_max_bytes, console, stops)
    finally:
        stop(dist)


def _train(shards: str | Path, out: Path, config: TrainConfig | None, resume: bool, dist: Dist,
           cache_dir: Path | None, cache_max_bytes: int, console: Console | None, stops: StopRequests) -> TrainResult:
    with ShardSet.open(shards, cache_dir=cache_dir, cache_max_bytes=cache_max_bytes) as shard_set:
        checkpoint = _resume_point(out, config, dist, shard_set) if resume else None
        if checkpoint is None:
            if (out / LAST).exists():
                raise FileExistsError(f"{out} already holds a run ({LAST}): pass --resume to continue it, or choose "
                                      "another --out")
            # best.pt, metrics.jsonl, loss.png and eval-*.json are replaced as the run goes: only in a folder of ours
            claim_folder(out, "tofg-model train")
        config = TrainConfig.from_dict(checkpoint.train_config) if config is None else config
        problems = training_problems(shard_set.manifest, (config.train_split, config.val_split))
        if problems:  # the checks tofg-data verify makes of the set
            raise ValueError(f"{shard_set.location}: cannot be trained on: {'; '.join(problems)}")
        run = _Run(out, config, dist, shard_set, checkpoint)
        with _progress_bars(console) as bars:
            for epoch in range(run.progress["epoch"], config.epochs):
                if config.patience and run.progress["epoch"] - run.best["epoch"] >= config.patience:
                    break  # converged: no better validation loss for `patience` epochs
                run.train_epoch(epoch, bars, stops)
                if dist.any(stops.requested):  # a signal during validation: the epoch's last.pt is written
                    raise TrainingInterrupted(out / LAST, epoch + 1, 0, stops.signum)
        has_test = config.test_split in shard_set.splits and shard_set.__len__(config.test_split) > 0
    if run.best["epoch"] == 0:  # every epoch's validation loss was NaN or infinite: there is no best.pt
        raise ValueError(f"{out}: the validation loss was not finite in any of {run.progress['epoch']} epochs "
                         f"({out / METRICS_FILE}), so no {BEST} was written; the run diverged: try a lower --lr "
                         "or --heading-weight, or --grad-clip-norm")

    if dist.is_main and not plot_curves(out / METRICS_FILE, out / PLOT) and console is not None:
        console.print(f"{PLOT}: {MISSING}", markup=False)  # [plots] is text, not a style
    dist.barrier()  # rank 0 has written best.pt (the run folder is on a file system every rank sees)
    test = None
    if has_test and (out / BEST).exists():
        test = evaluate_checkpoint(out / BEST, shards, config.test_split, batch_size=config.batch_size,
                                   workers=config.workers, cache_dir=cache_dir, cache_max_bytes=cache_max_bytes,
                                   dist=dist, out=out / f"eval-{config.test_split}.json")
        if console is not None:
            console.print(metrics_table(test, f"{out / BEST} (epoch {run.best['epoch']}) on {config.test_split}"))
    if console is not None:
        console.print(f"{run.progress['epoch']} epochs in {out}; best epoch {run.best['epoch']} "
                      f"(val loss {run.best['val_loss']:.4f})")
    return TrainResult(out, run.progress["epoch"], run.best["epoch"], run.best["val_loss"], test)


class _Run:
    """The state of a run between steps: model, optimizer, data and where the run stands."""

    def __init__(self, out: Path, config: TrainConfig, dist: Dist, shard_set: ShardSet,
                 checkpoint: Checkpoint | None) -> None:
        self.out, self.config, self.dist = out, config, dist
        self.identity = data_identity(shard_set.location, shard_set.manifest)
        torch.manual_seed(config.seed)  # the same initial weights on every rank
        self.model = bounded_model(config.model, config.model_config)
        self.progress: dict[str, Any] = {"epoch": 0, "batches_done": 0, "world_size": dist.world_size,
                                         "train_loss_sum": 0.0, "train_samples": 0, "seconds": 0.0,
                                         "stale_epochs": 0}
        self.best: dict[str, Any] = {"val_loss": math.inf, "epoch": 0}
        if checkpoint is not None:
            load_weights(self.model, checkpoint.state, out / LAST)
            self.progress = {"stale_epochs": 0, **checkpoint.progress, "world_size": dist.world_size}
            if not dist.is_main:  # rank 0 carries the interrupted epoch's loss sums of all ranks
                self.progress.update(train_loss_sum=0.0, train_samples=0)
            self.best = dict(checkpoint.best)
        self.model.to(dist.device)
        # fused: one kernel for all parameters instead of a loop over them, 5-6x less optimiser time
        # (2.2 against 13.5 ms a step for mmTransformer's 221 tensors on one CPU thread)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr,
                                          fused=dist.device.type in ("cpu", "cuda"))
        if checkpoint is not None:
            # the per-parameter moments from the checkpoint (checked to fit); the group settings are
            # the run's own (its lr: _resume_point refuses a change), never values read from a file
            own_groups = self.optimizer.state_dict()["param_groups"]
            self.optimizer.load_state_dict({"state": checkpoint.optimizer["state"], "param_groups": own_groups})
        cuda = dist.device.type == "cuda"
        objective = TrainingObjective(self.model, config.heading_weight)
        self.stepper = (DistributedDataParallel(objective, device_ids=[dist.device.index] if cuda else None)
                        if dist.distributed else objective)
        self.pin = cuda
        self.train_data = ShardBatches(shard_set, config.train_split, batch_size=config.batch_size, shuffle=True,
                                       seed=config.seed, buffer_size=config.buffer_size, rank=dist.rank,
                                       world_size=dist.world_size, num_workers=config.workers, equalise=True)
        self.val_data = ShardBatches(shard_set, config.val_split, batch_size=config.batch_size, shuffle=False,
                                     rank=dist.rank, world_size=dist.world_size, num_workers=config.workers)
        # metrics.jsonl keeps the lines of the epochs that last.pt has finished: after a crash between
        # an epoch's line and its last.pt, the epoch is trained again and its line written once
        self.records: list[dict[str, Any]] = []
        if dist.is_main:
            self.records = [r for r in read_metrics(out / METRICS_FILE) if r["epoch"] <= self.progress["epoch"]]
            _write_metrics(out / METRICS_FILE, self.records)

    def state(self) -> dict[str, Any]:
        """The checkpoint of where the run stands (``tofg_model.checkpoint`` has the layout)."""
        return {"model": {"name": self.config.model, "config": self.model.config.to_dict(),
                          "state": self.model.state_dict()},
                "optimizer": self.optimizer.state_dict(), "train_config": self.config.to_dict(),
                "data": self.identity, "progress": dict(self.progress), "best": dict(self.best)}

    def loss_totals(self) -> torch.Tensor:
        """[sum of train loss x samples, samples] of the epoch so far, over all ranks."""
        return self.dist.sum(torch.tensor([self.progress["train_loss_sum"], self.progress["train_samples"]],
                                          dtype=torch.float64))

    def train_epoch(self, epoch: int, bars: Progress, stops: StopRequests) -> None:
        """Train epoch ``epoch`` from where it stands, validate, write checkpoints and the metrics line."""
        config, dist, progress = self.config, self.dist, self.progress
        self.train_data.set_epoch(epoch, progress["batches_done"])
        steps = self.train_data.steps()
        task = bars.add_task(f"epoch {epoch + 1}/{config.epochs}", total=steps, completed=progress["batches_done"],
                             loss=math.nan)
        self.stepper.train()
        tick = time.perf_counter()
        for step, batch in enumerate(make_loader(self.train_data, pin_memory=self.pin),
                                     start=progress["batches_done"]):
            torch.manual_seed(step_seed(config.seed, epoch, step, dist.rank))
            for group in self.optimizer.param_groups:  # a function of the step alone: resumes exactly
                group["lr"] = learning_rate(config.lr, config.schedule, config.warmup_steps, epoch * steps + step,
                                            config.epochs * steps, progress["stale_epochs"])
            batch = batch.to(dist.device)
            loss = self.stepper(batch)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip_norm:
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), config.grad_clip_norm)
            self.optimizer.step()
            progress["train_loss_sum"] += loss.item() * batch.num_samples
            progress["train_samples"] += batch.num_samples
            progress["batches_done"] = step + 1
            bars.update(task, completed=step + 1, loss=progress["train_loss_sum"] / progress["train_samples"])
            if dist.any(stops.requested):
                progress["seconds"] += time.perf_counter() - tick
                sums = self.loss_totals()  # rank 0 carries them on after a resume
                progress.update(train_loss_sum=sums[0].item(), train_samples=int(sums[1].item()))
                if dist.is_main:
                    save_checkpoint(self.out / LAST, self.state())
                raise TrainingInterrupted(self.out / LAST, epoch, step + 1, stops.signum)
        progress["seconds"] += time.perf_counter() - tick

        loss_sum, samples = self.loss_totals().tolist()
        val = run_evaluation(self.model, make_loader(self.val_data, pin_memory=self.pin), dist, config.val_split,
                             config.heading_weight)
        record = {"epoch": epoch + 1, "train_loss": loss_sum / samples, "val_loss": val.loss,
                  **{f"val_{m}": getattr(val, m) for m in METRICS}, "train_samples": int(samples),
                  "val_samples": val.samples, "seconds": progress["seconds"],
                  "samples_per_s": samples / progress["seconds"]}
        progress.update(epoch=epoch + 1, batches_done=0, train_loss_sum=0.0, train_samples=0, seconds=0.0)
        improved = val.loss < self.best["val_loss"]
        if improved:
            self.best = {"val_loss": val.loss, "epoch": epoch + 1}
        else:
            progress["stale_epochs"] += 1
        if dist.is_main:
            if improved:
                save_checkpoint(self.out / BEST, self.state())
            self.records.append(record)
            _write_metrics(self.out / METRICS_FILE, self.records)
            save_checkpoint(self.out / LAST, self.state())  # last: until it is written, the epoch is not done
        bars.update(task, description=f"epoch {epoch + 1}/{config.epochs} val {val.loss:.3f} ade {val.ade:.3f}"
                                      f"{' *' if improved else ''}")


def _resume_point(out: Path, config: TrainConfig | None, dist: Dist, shard_set: ShardSet) -> Checkpoint:
    """``last.pt`` of the run in ``out``, checked against what the resumed run would change."""
    checkpoint = read_checkpoint(out / LAST)
    check_shards(checkpoint, shard_set.location, shard_set.manifest)
    if checkpoint.config_hash != shard_set.manifest.config_hash:
        raise ValueError(f"--resume needs the shards the run was trained on: {shard_set.location} has manifest "
                         f"config hash {shard_set.manifest.config_hash}, the run {checkpoint.config_hash}")
    if config is not None:
        saved = checkpoint.train_config
        defaults = TrainConfig().to_dict()  # a run saved before a setting existed had its default
        changed = [f"{k}: run {saved.get(k, defaults[k])!r}, now {v!r}" for k, v in config.to_dict().items()
                   if k not in RESUMABLE and saved.get(k, defaults[k]) != v]
        if changed:
            raise ValueError("--resume continues a run with its own settings; only "
                             f"{', '.join(RESUMABLE)} may change: " + "; ".join(changed))
    progress = checkpoint.progress
    if progress["batches_done"] and progress["world_size"] != dist.world_size:
        raise ValueError(f"the run stopped mid-epoch with {progress['world_size']} processes; resume it with as "
                         f"many (now {dist.world_size}), or from an epoch boundary")
    return checkpoint


def _progress_bars(console: Console | None) -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("loss {task.fields[loss]:.3f}"), TimeElapsedColumn(), TimeRemainingColumn(),
                    console=console, disable=console is None)


def _write_metrics(path: Path, records: list[dict[str, Any]]) -> None:
    # rewritten whole and atomically (a few dozen lines): a crash cannot leave half a line
    write_text_atomic(path, "".join(json_text(r, sort_keys=True) + "\n" for r in records))


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """The lines of a ``metrics.jsonl`` (none if it is missing), each checked to be an epoch's
    record, a number that was not finite (written as null) as NaN again: a ``ValueError`` naming
    the file and line otherwise."""
    if not path.exists():
        return []
    records = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if line.strip():
            records.append(_metrics_record(line, f"{path}: line {number}"))
    return records


def _metrics_record(line: str, where: str) -> dict[str, Any]:
    """One line of ``metrics.jsonl``: a JSON object whose ``epoch`` is an int >= 1 and whose values
    that are read back (``METRIC_NUMBERS``) are numbers or null (NaN)."""
    try:
        record = json.loads(line)
    except ValueError as exc:
        raise ValueError(f"{where}: not JSON ({exc})") from None
    if not isinstance(record, dict):
        raise ValueError(f"{where}: not a JSON object of an epoch's metrics")
    epoch = record.get("epoch")
    if type(epoch) is not int or epoch < 1:
        raise ValueError(f"{where}: 'epoch' is {epoch!r}, not an integer >= 1")
    record = {k: math.nan if v is None else v for k, v in record.items()}
    bad = [k for k in METRIC_NUMBERS if type(record.get(k)) not in (int, float)]
    if bad:
        raise ValueError(f"{where}: not a number: {', '.join(f'{k!r} ({record.get(k)!r})' for k in bad)}")
    return record


def plot_curves(metrics: Path, png: Path) -> bool:
    """``loss.png``: train and validation loss, and validation ADE / FDE, per epoch; False (and no
    file) without matplotlib."""
    plt = pyplot()
    if plt is None:
        return False
    from matplotlib.ticker import MaxNLocator

    records = read_metrics(metrics)
    epochs = [r["epoch"] for r in records]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    left.plot(epochs, [r["train_loss"] for r in records], marker=".", label="train")
    left.plot(epochs, [r["val_loss"] for r in records], marker=".", label="val")
    left.set(xlabel="epoch", ylabel="imitation loss", title="loss")
    right.plot(epochs, [r["val_ade"] for r in records], marker=".", label="ADE")
    right.plot(epochs, [r["val_fde"] for r in records], marker=".", label="FDE")
    right.set(xlabel="epoch", ylabel="m", title="validation displacement error")
    for ax in (left, right):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_output(png) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return True

