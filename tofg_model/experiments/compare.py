"""`tofg-model compare`: the paper's comparisons in one run. Every model is trained by the same loop
on the same shards with the same budget, once per seed, its best-validation checkpoint evaluated on
the same split; the reference predictors (``tofg_model.models.REFERENCES``) are evaluated beside
them; the inference time of all of them is measured side by side on the same batches.

Writes into the report folder:

- ``compare.md``: Table III (ADE, AHE, FDE, FHE as mean +- standard deviation over the seeds,
  minADE / minFDE of multi-mode models, parameters, training time per epoch, inference time per
  sample), each model's margin over constant velocity per seed, and Table I (LaneGCN's two
  attention orders) when the shards are lane-change scenarios and both orders ran;
- ``compare.json``: the same, with every seed's numbers and each run's validation curve;
- ``compare.png``: the errors as grouped bars with the seed spread;
- ``curves.png``: validation ADE per epoch of every model (mean over seeds, the spread shaded)
  beside the reference predictors' validation ADE.

Runs live in ``runs/<model>/seed-<k>``; one that is there already is resumed, a finished one reused.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tofg_data.atomic_files import atomic_output, json_text, write_text_atomic
from tofg_data.output_folders import claim_folder
from tofg_data.shards.shard_set import DEFAULT_CACHE_MAX_BYTES, ShardSet
from tofg_data.tofg.factorised import materialiser
from tofg_data.tofg.sample import decode_provenance
from tofg_model.training.budget import BUDGETS
from tofg_model.checkpoint import model_from_checkpoint, read_checkpoint
from tofg_model.data.batch import TofgBatch, collate
from tofg_model.evaluate import UNITS, EvalResult, evaluate_checkpoint, evaluate_reference
from tofg_model.metrics import BEST_MODE_METRICS
from tofg_model.models import MODELS, REFERENCES, build_model
from tofg_model.models.parameters import count_parameters
from tofg_model.pictures import pyplot
from tofg_model.training.train import TrainConfig, read_metrics, train

PAPER_MODELS = ("tofg-gat", "lanegcn", "hivt", "mmtransformer")
LANEGCN_ORDERS = ("lanegcn", "lanegcn-a2a-first")
ERRORS = ("ade", "ahe", "fde", "fhe")
FLOOR = "constant-velocity"  # the reference drawn as the floor of the curves
# a model beats the best reference predictor on a seed only by at least this share of its error:
# a margin that rounds to nothing is a tie, not a win
WIN_MARGIN = 0.01
_PAPER = BUDGETS["paper"]


@dataclass(frozen=True)
class CompareConfig:
    """The shared budget (defaults: the paper's protocol) and what is compared."""

    models: tuple[str, ...] = PAPER_MODELS + ("lanegcn-a2a-first",)
    references: tuple[str, ...] = tuple(REFERENCES)
    seeds: tuple[int, ...] = (0,)
    epochs: int = _PAPER.epochs
    lr: float = _PAPER.lr
    batch_size: int = _PAPER.batch_size
    schedule: str = _PAPER.schedule
    warmup_steps: int = _PAPER.warmup_steps
    grad_clip_norm: float = _PAPER.grad_clip_norm
    patience: int = _PAPER.patience
    workers: int = 0
    split: str = "test"  # evaluated split (val when the shards have no test split)
    timing_batches: int = 8  # batches of the evaluated split timed for inference, per model
    timing_rounds: int = 3  # the models take turns; each keeps its best round
    model_configs: dict[str, dict] = field(default_factory=dict)  # per model: settings over its defaults

    def __post_init__(self) -> None:
        unknown = [m for m in self.models if m not in MODELS] + [r for r in self.references if r not in REFERENCES]
        if unknown or not self.models:
            raise ValueError(f"unknown model(s) {', '.join(unknown)}; choose from {', '.join(sorted(MODELS))} "
                             f"(references: {', '.join(REFERENCES)})")
        configs = self.model_configs
        if not isinstance(configs, dict) or not all(isinstance(c, dict) for c in configs.values()):
            raise ValueError(f"model_configs must map model names to JSON objects of settings, got {configs!r}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct and at least one, got {self.seeds!r}")

    def train_config(self, model: str, seed: int) -> TrainConfig:
        """The training run of ``model`` with ``seed``."""
        return TrainConfig(model=model, model_config=self.model_configs.get(model, {}), epochs=self.epochs,
                           lr=self.lr, batch_size=self.batch_size, seed=seed, schedule=self.schedule,
                           warmup_steps=self.warmup_steps, grad_clip_norm=self.grad_clip_norm,
                           patience=self.patience, workers=self.workers)


@dataclass(frozen=True)
class ModelRow:
    """One model or reference predictor: errors as means over seeds (``spread``: their standard
    deviations, 0 for one seed), every seed's errors in ``per_seed``."""

    model: str
    reference: bool
    parameters: int
    ade: float
    ahe: float
    fde: float
    fhe: float
    min_ade: float
    min_fde: float
    spread: dict[str, float]
    per_seed: dict[str, dict[str, float]]  # str(seed) -> metric -> value
    samples: int
    train_s_per_epoch: float  # NaN for a reference
    inference_ms_per_sample: float
    best_epochs: dict[str, int]  # str(seed) -> best-validation epoch
    curves: dict[str, list[float]]  # str(seed) -> validation ADE per epoch; a reference: [its val ADE]
    elapsed: dict[str, list[float]]  # str(seed) -> training seconds at the end of each epoch; a reference: {}


@dataclass(frozen=True)
class CompareReport:
    rows: tuple[ModelRow, ...]
    split: str
    kinds: dict[str, int]  # scenario kinds of the evaluated split
    markdown: Path
    json: Path
    picture: Path | None  # None without matplotlib (tofg_model/pictures.py)
    curves: Path | None
    compute: Path | None


def parse_models(text: str) -> tuple[str, ...]:
    """'all' (the paper's four plus LaneGCN's second order), 'paper' (the four), or a comma list."""
    if text == "all":
        return CompareConfig().models
    if text == "paper":
        return PAPER_MODELS
    return tuple(m.strip() for m in text.split(",") if m.strip())


def compare(shards: str | Path, out: Path, config: CompareConfig = CompareConfig(), *, device: str = "auto",
            cache_dir: Path | None = None, cache_max_bytes: int = DEFAULT_CACHE_MAX_BYTES,
            console=None) -> CompareReport:
    """Train and evaluate ``config.models`` once per seed on ``shards``, evaluate the reference
    predictors on the same split, and write the report into ``out``. ``cache_dir``,
    ``cache_max_bytes``: as in ``ShardSet.open``."""
    out = Path(out)
    claim_folder(out, "tofg-model compare")  # compare.* and runs/ are replaced: only in a folder of ours
    cache = {"cache_dir": cache_dir, "cache_max_bytes": cache_max_bytes}
    with ShardSet.open(shards, **cache) as shard_set:
        split = _evaluated_split(config.split, shard_set.splits, shard_set.location)
        transform = materialiser(shard_set.manifest.config)
        kinds = Counter(decode_provenance(s["provenance"]).get("kind", "")
                        for s in shard_set.samples(split, transform=transform))
        first = list(islice(shard_set.samples(split, transform=transform), config.batch_size * config.timing_batches))
        timing = [collate(first[i:i + config.batch_size])
                  for i in range(0, len(first), config.batch_size)]
    rows, timed = [], {}
    for name in config.models:
        per_seed, best_epochs, curves, elapsed, seconds = {}, {}, {}, {}, []
        for seed in config.seeds:
            run = out / "runs" / name / f"seed-{seed}"
            if console is not None:
                console.print(f"[bold]{name}[/bold] seed {seed} -> {run}")
            result = train(shards, run, config.train_config(name, seed), resume=(run / "last.pt").exists(),
                           device=device, console=console, **cache)
            # train() has evaluated best.pt on the test split already (into the run's eval-test.json)
            evaluated = result.test if result.test is not None and result.test.split == split else \
                evaluate_checkpoint(run / "best.pt", shards, split, device=device, workers=config.workers,
                                    out=run / f"eval-{split}.json", **cache)
            per_seed[str(seed)] = _errors(evaluated)
            best_epochs[str(seed)] = result.best_epoch
            epochs = read_metrics(run / "metrics.jsonl")
            curves[str(seed)] = [e["val_ade"] for e in epochs]
            elapsed[str(seed)] = [float(t) for t in np.cumsum([e["seconds"] for e in epochs])]
            seconds.append(sum(e["seconds"] for e in epochs) / max(len(epochs), 1))
        model = model_from_checkpoint(read_checkpoint(out / "runs" / name / f"seed-{config.seeds[0]}" / "best.pt"))
        timed[name] = model.eval()
        rows.append(_row(name, False, count_parameters(model), per_seed, evaluated.samples, float(np.mean(seconds)),
                         best_epochs, curves, elapsed))
    for name in config.references:
        reference = build_model(name).eval()
        on_split, on_val = (evaluate_reference(name, shards, s, device=device, batch_size=config.batch_size,
                                               workers=config.workers, **cache) for s in (split, "val"))
        timed[name] = reference
        rows.append(_row(name, True, 0, {"-": _errors(on_split)}, on_split.samples, math.nan, {}, {"-": [on_val.ade]},
                         {}))
    inference = inference_ms_per_sample(timed, timing, config.timing_rounds)
    report_rows = tuple(ModelRow(**{**r, "inference_ms_per_sample": inference[r["model"]]}) for r in rows)
    return _write_report(out, report_rows, split, dict(sorted(kinds.items())), config)


def _evaluated_split(split: str, splits: tuple[str, ...], location: str) -> str:
    """``split``, or val in place of a test split the shards lack (sets built without one); any
    other split that is not there is refused, naming those that are."""
    if split in splits:
        return split
    if split == "test" and "val" in splits:
        return "val"
    raise ValueError(f"{location} has no split {split!r} to evaluate (splits: {', '.join(splits) or 'none'})")


def _errors(result: EvalResult) -> dict[str, float]:
    return {k: getattr(result, k) for k in ERRORS + BEST_MODE_METRICS}


def _row(name: str, reference: bool, parameters: int, per_seed: dict[str, dict[str, float]], samples: int,
         train_s: float, best_epochs: dict[str, int], curves: dict[str, list[float]],
         elapsed: dict[str, list[float]]) -> dict[str, Any]:
    keys = ERRORS + BEST_MODE_METRICS
    values = {k: np.array([s[k] for s in per_seed.values()]) for k in keys}  # NaN stays NaN (no minADE)
    means = {k: float(v.mean()) for k, v in values.items()}
    spread = {k: float(v.std()) for k, v in values.items()}  # population standard deviation; 0 for one seed
    return dict(model=name, reference=reference, parameters=parameters, **means, spread=spread, per_seed=per_seed,
                samples=samples, train_s_per_epoch=train_s, best_epochs=best_epochs, curves=curves, elapsed=elapsed)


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
    models = tuple(r for r in rows if not r.reference)
    seeds = ", ".join(map(str, config.seeds))
    clip = f"at norm {config.grad_clip_norm:g}" if config.grad_clip_norm else "off"
    lines = [f"# Comparison on the {split} split ({rows[0].samples} samples; kinds: "
             f"{', '.join(f'{k} {v}' for k, v in kinds.items())})", "",
             f"Budget: {config.epochs} epochs{_patience(config)}, lr {config.lr:g} ({config.schedule}, {config.warmup_steps} warm-up "
             f"steps), batch {config.batch_size}, gradient clipping {clip}, seeds {seeds}; "
             "the best-validation checkpoint of each run. Errors are the mean over the seeds +- their standard "
             "deviation; reference predictors have no parameters and no seeds. Inference timed side by side on "
             "the same batches.", "", "## Table III: trajectory prediction", ""]
    lines += _table(rows)
    references = [r for r in rows if r.reference]
    if references:
        best_ade, best_fde = (min(references, key=lambda r: getattr(r, k)) for k in ("ade", "fde"))
        lines += ["", "## Margin over the best reference predictor", "",
                  f"The best reference predictor's error minus the model's, per seed (positive: the model is "
                  f"better); the best on this split is {best_ade.model} by ADE ({best_ade.ade:.4f} m) and "
                  f"{best_fde.model} by FDE ({best_fde.fde:.4f} m). A seed counts as a win only by a margin of at "
                  f"least {WIN_MARGIN:.0%} of that error; less is a tie.", "",
                  "| model | ADE margin (m) per seed | FDE margin (m) per seed | beats it on every seed |",
                  "|---|---|---|---|"]
        for r in models:
            ade = [best_ade.ade - s["ade"] for s in r.per_seed.values()]
            fde = [best_fde.fde - s["fde"] for s in r.per_seed.values()]
            every = (all(a >= WIN_MARGIN * best_ade.ade for a in ade)
                     and all(f >= WIN_MARGIN * best_fde.fde for f in fde))
            lines.append(f"| {r.model} | {', '.join(f'{a:+.3f}' for a in ade)} | "
                         f"{', '.join(f'{f:+.3f}' for f in fde)} | {'yes' if every else '**no**'} |")
    floor = by_name.get(FLOOR)
    tofg = by_name.get("tofg-gat")
    if tofg is not None and len(models) > 1:
        lines += ["", "TOFG-GAT relative to each model (ratio of times; below 1 is faster):", "",
                  "| model | training time per epoch | inference time per sample |", "|---|---|---|"]
        lines += [f"| {r.model} | {tofg.train_s_per_epoch / r.train_s_per_epoch:.2f} | "
                  f"{tofg.inference_ms_per_sample / r.inference_ms_per_sample:.2f} |" for r in models if r is not tofg]
    lane_change = set(kinds) == {"lane-change"}
    table_i = lane_change and all(m in by_name for m in LANEGCN_ORDERS)
    if table_i:
        lines += ["", "## Table I: LaneGCN attention orders on lane changes", ""]
        lines += _table(tuple(by_name[m] for m in LANEGCN_ORDERS) + ((floor,) if floor else ()))
    lines += ["", "## Training", "", "Per seed: epochs run, the best-validation epoch, training wall seconds "
              "(validation left out).", "", "| model | " + " | ".join(f"seed {s}" for s in config.seeds) + " |",
              "|---" * (len(config.seeds) + 1) + "|"]
    lines += [f"| {r.model} | " + " | ".join(
        f"{len(r.curves[str(s)])} / {r.best_epochs[str(s)]} / {r.elapsed[str(s)][-1]:.0f} s" if r.elapsed.get(str(s))
        else "-" for s in config.seeds) + " |" for r in models]
    lines += ["", "Validation ADE per epoch: `curves.png`; against training wall time: `compute.png`; errors as "
              "bars: `compare.png`."]
    markdown = out / "compare.md"
    write_text_atomic(markdown, "\n".join(lines) + "\n")
    config_record = {**asdict(config), "seeds": list(config.seeds)}
    record = {"split": split, "kinds": kinds, "config": config_record, "rows": [asdict(r) for r in rows],
              "table_i": table_i}
    json_path = out / "compare.json"
    write_text_atomic(json_path, json_text(record, indent=2, sort_keys=True) + "\n")
    return CompareReport(rows, split, kinds, markdown, json_path, _plot(rows, out / "compare.png"),
                         _plot_curves(rows, out / "curves.png"), _plot_compute(rows, out / "compute.png"))


def _patience(config: CompareConfig) -> str:
    return f" at most, stopping after {config.patience} without a better validation loss" if config.patience else ""


def _cell(row: ModelRow, key: str, best: float) -> str:
    value = getattr(row, key)
    if math.isnan(value):
        return "-"
    text = f"{value:.4f}" + (f" +- {row.spread[key]:.4f}" if len(row.per_seed) > 1 else "")
    return f"**{text}**" if value == best else text


def _table(rows: tuple[ModelRow, ...]) -> list[str]:
    head = ["| metric | " + " | ".join(r.model for r in rows) + " |", "|---" * (len(rows) + 1) + "|"]
    body = []
    for key in ERRORS + BEST_MODE_METRICS:
        values = [getattr(r, key) for r in rows if not math.isnan(getattr(r, key))]
        if not values:
            continue
        label = f"{key.upper()} ({UNITS[key]})" if key in ERRORS else f"min{key[4:].upper()} over proposals (m)"
        body.append(f"| {label} | " + " | ".join(_cell(r, key, min(values)) for r in rows) + " |")
    body.append("| parameters | " + " | ".join(f"{r.parameters:,}" for r in rows) + " |")
    body.append("| training s / epoch | " + " | ".join(
        "-" if r.reference else f"{r.train_s_per_epoch:.2f}" for r in rows) + " |")
    body.append("| inference ms / sample | " + " | ".join(f"{r.inference_ms_per_sample:.2f}" for r in rows) + " |")
    return head + body


def _integer_ticks():
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(integer=True)


def _save(plt, fig, path: Path) -> Path:
    """Lay ``fig`` out, write it to ``path`` atomically as PNG and close it."""
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def _plot(rows: tuple[ModelRow, ...], path: Path) -> Path | None:
    plt = pyplot()
    if plt is None:
        return None
    fig, axes = plt.subplots(1, len(ERRORS), figsize=(4 * len(ERRORS), 3.6))
    colours = plt.get_cmap("tab10")(np.arange(len(rows)) % 10)
    for ax, key in zip(axes, ERRORS):
        ax.bar(range(len(rows)), [getattr(r, key) for r in rows], yerr=[r.spread[key] for r in rows], capsize=3,
               color=colours)
        for i, r in enumerate(rows):
            if r.reference:
                ax.patches[i].set_hatch("//")
        ax.set_xticks(range(len(rows)), [r.model for r in rows], rotation=30, ha="right", fontsize=8)
        ax.set_title(f"{key.upper()} ({UNITS[key]})")
    fig.suptitle("hatched: reference predictors; bars: mean over seeds, whiskers: standard deviation", fontsize=9)
    return _save(plt, fig, path)


def _curve_figure(rows: tuple[ModelRow, ...]):
    """(pyplot, figure, axes, colours, the top of the y range) for a picture of validation curves,
    or None without matplotlib."""
    plt = pyplot()
    if plt is None:
        return None
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    learned = [v for r in rows if not r.reference for c in r.curves.values() for v in c]
    floor = [r.curves["-"][0] for r in rows if r.model == FLOOR]
    top = 1.25 * max(learned + floor)  # a far-off reference (standing still) would flatten every curve
    return plt, fig, ax, plt.get_cmap("tab10"), top


def _plot_curves(rows: tuple[ModelRow, ...], path: Path) -> Path | None:
    figure = _curve_figure(rows)
    if figure is None:
        return None
    plt, fig, ax, colours, top = figure
    for i, r in enumerate(rows):
        if r.reference:
            value = r.curves["-"][0]
            shown = f"{r.model} (val)" if value <= top else f"{r.model} (val, {value:.1f} m: off the plot)"
            ax.axhline(value, color="0.4", linestyle=("--", ":", "-.")[i % 3], linewidth=1, label=shown)
            continue
        longest = max(len(c) for c in r.curves.values())
        runs = np.full((len(r.curves), longest), np.nan)
        for j, c in enumerate(r.curves.values()):
            runs[j, :len(c)] = c
        epochs = np.arange(1, longest + 1)
        mean = np.nanmean(runs, 0)
        ax.plot(epochs, mean, marker=".", color=colours(i % 10), label=r.model)
        if len(runs) > 1:
            ax.fill_between(epochs, np.nanmin(runs, 0), np.nanmax(runs, 0), color=colours(i % 10), alpha=0.15)
    ax.set(xlabel="epoch", ylabel="validation ADE (m)", title="validation ADE per epoch (mean over seeds; band: min-max)",
           ylim=(0, top))
    ax.xaxis.set_major_locator(_integer_ticks())
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(plt, fig, path)


def _plot_compute(rows: tuple[ModelRow, ...], path: Path) -> Path | None:
    """Validation ADE against training wall seconds, every run of every model on one picture: which
    model is best for a given time on this machine."""
    figure = _curve_figure(rows)
    if figure is None:
        return None
    plt, fig, ax, colours, top = figure
    for i, r in enumerate(rows):
        if r.reference:
            if r.curves["-"][0] <= top:
                ax.axhline(r.curves["-"][0], color="0.4", linestyle=("--", ":", "-.")[i % 3], linewidth=1,
                           label=f"{r.model} (val)")
            continue
        for j, seed in enumerate(r.curves):
            ax.plot(r.elapsed[seed], r.curves[seed], marker=".", color=colours(i % 10), alpha=0.8,
                    label=r.model if j == 0 else None)
    ax.set(xlabel="training wall time (s, this machine)", ylabel="validation ADE (m)", xscale="log",
           title="validation ADE against training time (one line per seed)", ylim=(0, top))
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _save(plt, fig, path)
