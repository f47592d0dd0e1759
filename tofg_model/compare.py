"""`tofg-model compare`: the paper's comparisons in one run. Every model is trained by the same loop
on the same shards with the same seed and budget, its best-validation checkpoint evaluated on the
same split, and the inference time of all of them measured side by side on the same batches.

Writes ``compare.json``, ``compare.md`` (Table III: ADE, AHE, FDE, FHE, parameters, training time
per epoch, inference time per sample; Table I, LaneGCN's two attention orders, when the shards are
lane-change scenarios and both orders ran) and ``compare.png`` (the errors as grouped bars).
"""

from __future__ import annotations

import json
import time
from collections import Counter
from itertools import islice
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from tofg_data.atomic_files import atomic_output, write_text_atomic
from tofg_data.shards.shard_set import ShardSet
from tofg_data.tofg.factorised import materialise
from tofg_data.tofg.sample import decode_provenance
from tofg_model.checkpoint import load_checkpoint, model_from_checkpoint
from tofg_model.data.batch import TofgBatch, collate
from tofg_model.evaluate import evaluate_checkpoint
from tofg_model.models import MODELS, count_parameters
from tofg_model.train import TrainConfig, read_metrics, train

PAPER_MODELS = ("tofg-gat", "lanegcn", "hivt", "mmtransformer")
LANEGCN_ORDERS = ("lanegcn", "lanegcn-a2a-first")
ERRORS = ("ade", "ahe", "fde", "fhe")
UNITS = {"ade": "m", "fde": "m", "ahe": "rad", "fhe": "rad"}


@dataclass(frozen=True)
class CompareConfig:
    """The shared budget; defaults are the paper's protocol."""

    models: tuple[str, ...] = PAPER_MODELS + ("lanegcn-a2a-first",)
    epochs: int = 60
    lr: float = 1e-5
    batch_size: int = 3
    seed: int = 0
    workers: int = 0
    split: str = "test"  # evaluated split (val when the shards have no test split)
    timing_batches: int = 8  # batches of the evaluated split timed for inference, per model
    timing_rounds: int = 3  # the models take turns; each keeps its best round
    model_configs: dict[str, dict] = field(default_factory=dict)  # per model: settings over its defaults

    def __post_init__(self) -> None:
        unknown = [m for m in self.models if m not in MODELS]
        if unknown or not self.models:
            raise ValueError(f"unknown model(s) {', '.join(unknown)}; choose from {', '.join(sorted(MODELS))}")


@dataclass(frozen=True)
class ModelRow:
    model: str
    parameters: int
    ade: float
    ahe: float
    fde: float
    fhe: float
    samples: int
    train_s_per_epoch: float
    inference_ms_per_sample: float
    best_epoch: int


@dataclass(frozen=True)
class CompareReport:
    rows: tuple[ModelRow, ...]
    split: str
    kinds: dict[str, int]  # scenario kinds of the evaluated split
    markdown: Path
    json: Path
    picture: Path


def parse_models(text: str) -> tuple[str, ...]:
    """'all' (the paper's four plus LaneGCN's second order), 'paper' (the four), or a comma list."""
    if text == "all":
        return CompareConfig().models
    if text == "paper":
        return PAPER_MODELS
    return tuple(m.strip() for m in text.split(",") if m.strip())


def compare(shards: str | Path, out: Path, config: CompareConfig = CompareConfig(), *, device: str = "auto",
            cache_dir: Path | None = None, console=None) -> CompareReport:
    """Train and evaluate ``config.models`` on ``shards`` (runs in ``out/runs/<model>``; a run that
    is there already is resumed, a finished one reused) and write the report into ``out``."""
    out = Path(out)
    with ShardSet.open(shards, cache_dir=cache_dir) as shard_set:
        split = config.split if config.split in shard_set.splits else "val"
        kinds = Counter(decode_provenance(s["provenance"]).get("kind", "") for s in shard_set.samples(split))
        first = list(islice(shard_set.samples(split), config.batch_size * config.timing_batches))
        timing = [collate([materialise(s) for s in first[i:i + config.batch_size]])
                  for i in range(0, len(first), config.batch_size)]
    rows, models = [], {}
    for name in config.models:
        run = out / "runs" / name
        if console is not None:
            console.print(f"[bold]{name}[/bold] -> {run}")
        train_config = TrainConfig(model=name, model_config=config.model_configs.get(name, {}), epochs=config.epochs,
                                   lr=config.lr, batch_size=config.batch_size, seed=config.seed, workers=config.workers)
        result = train(shards, run, train_config, resume=(run / "last.pt").exists(), device=device,
                       cache_dir=cache_dir, console=console)
        evaluated = evaluate_checkpoint(run / "best.pt", shards, split, device=device, cache_dir=cache_dir,
                                        workers=config.workers)
        epochs = read_metrics(run / "metrics.jsonl")
        models[name] = model_from_checkpoint(load_checkpoint(run / "best.pt")).eval()
        rows.append(dict(model=name, parameters=count_parameters(models[name]),
                         **{k: getattr(evaluated, k) for k in ERRORS}, samples=evaluated.samples,
                         train_s_per_epoch=sum(e["seconds"] for e in epochs) / max(len(epochs), 1),
                         best_epoch=result.best_epoch))
    inference = inference_ms_per_sample(models, timing, config.timing_rounds)
    report_rows = tuple(ModelRow(**r, inference_ms_per_sample=inference[r["model"]]) for r in rows)
    return _write_report(out, report_rows, split, dict(sorted(kinds.items())), config)


def inference_ms_per_sample(models: dict[str, torch.nn.Module], batches: list[TofgBatch], rounds: int
                            ) -> dict[str, float]:
    """Milliseconds per sample of each model's forward pass over the same batches (CPU, no grad),
    the models taking turns round after round; the best round counts (the machine is shared)."""
    samples = sum(b.num_samples for b in batches)
    best = {name: float("inf") for name in models}
    with torch.no_grad():
        for name, model in models.items():  # warm-up: first calls allocate
            model(batches[0])
        for _ in range(rounds):
            for name, model in models.items():
                t = time.perf_counter()
                for batch in batches:
                    model(batch)
                best[name] = min(best[name], (time.perf_counter() - t) * 1e3 / samples)
    return best


def _write_report(out: Path, rows: tuple[ModelRow, ...], split: str, kinds: dict[str, int],
                  config: CompareConfig) -> CompareReport:
    out.mkdir(parents=True, exist_ok=True)
    by_name = {r.model: r for r in rows}
    lines = [f"# Comparison on the {split} split ({rows[0].samples} samples; kinds: "
             f"{', '.join(f'{k} {v}' for k, v in kinds.items())})", "",
             f"Budget: {config.epochs} epochs, lr {config.lr:g}, batch {config.batch_size}, seed {config.seed}; "
             "the best-validation checkpoint of each model; inference timed side by side on the same batches.",
             "", "## Table III: trajectory prediction", ""]
    lines += _table(rows)
    tofg = by_name.get("tofg-gat")
    if tofg is not None and len(rows) > 1:
        lines += ["", "TOFG-GAT relative to each model (ratio of times; below 1 is faster):", "",
                  "| model | training time per epoch | inference time per sample |", "|---|---|---|"]
        lines += [f"| {r.model} | {tofg.train_s_per_epoch / r.train_s_per_epoch:.2f} | "
                  f"{tofg.inference_ms_per_sample / r.inference_ms_per_sample:.2f} |" for r in rows if r is not tofg]
    lane_change = set(kinds) == {"lane-change"}
    if lane_change and all(m in by_name for m in LANEGCN_ORDERS):
        lines += ["", "## Table I: LaneGCN attention orders on lane changes", ""]
        lines += _table(tuple(by_name[m] for m in LANEGCN_ORDERS))
    markdown = out / "compare.md"
    write_text_atomic(markdown, "\n".join(lines) + "\n")
    record = {"split": split, "kinds": kinds, "config": asdict(config), "rows": [asdict(r) for r in rows],
              "table_i": lane_change and all(m in by_name for m in LANEGCN_ORDERS)}
    json_path = out / "compare.json"
    write_text_atomic(json_path, json.dumps(record, indent=2, sort_keys=True) + "\n")
    picture = _plot(rows, out / "compare.png")
    return CompareReport(rows, split, kinds, markdown, json_path, picture)


def _table(rows: tuple[ModelRow, ...]) -> list[str]:
    head = ["| metric | " + " | ".join(r.model for r in rows) + " |", "|---" * (len(rows) + 1) + "|"]
    body = []
    for key in ERRORS:
        best = min(getattr(r, key) for r in rows)
        cells = [(f"**{getattr(r, key):.4f}**" if getattr(r, key) == best else f"{getattr(r, key):.4f}") for r in rows]
        body.append(f"| {key.upper()} ({UNITS[key]}) | " + " | ".join(cells) + " |")
    body.append("| parameters | " + " | ".join(f"{r.parameters:,}" for r in rows) + " |")
    body.append("| training s / epoch | " + " | ".join(f"{r.train_s_per_epoch:.2f}" for r in rows) + " |")
    body.append("| inference ms / sample | " + " | ".join(f"{r.inference_ms_per_sample:.2f}" for r in rows) + " |")
    return head + body


def _plot(rows: tuple[ModelRow, ...], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(ERRORS), figsize=(4 * len(ERRORS), 3.6))
    colours = plt.get_cmap("tab10")(np.arange(len(rows)))
    for ax, key in zip(axes, ERRORS):
        values = [getattr(r, key) for r in rows]
        ax.bar(range(len(rows)), values, color=colours)
        ax.set_xticks(range(len(rows)), [r.model for r in rows], rotation=30, ha="right", fontsize=8)
        ax.set_title(f"{key.upper()} ({UNITS[key]})")
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
