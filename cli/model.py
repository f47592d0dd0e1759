"""`tofg-model`: training and evaluation on TOFG shards. Thin: parse, call the library, print."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

app = typer.Typer(
    help="TOFG models: stream TOFG shards to train and evaluate TOFG-GAT and the baselines.",
    no_args_is_help=True,
    add_completion=False,
)
console = Console()
if not console.is_terminal:  # logs and CI: wide enough that tables and progress lines stay readable
    console = Console(width=160)


def _error(message: object) -> None:
    """An error line; the message is printed as text (paths and reasons may hold brackets)."""
    console.print(f"[red]error:[/red] {escape(str(message))}")


@app.callback()
def main() -> None:
    """TOFG models: stream TOFG shards to train and evaluate TOFG-GAT and the baselines."""


@app.command()
def device() -> None:
    """Show the torch build, thread count and accelerators this machine offers for training."""
    from tofg_model.device import describe_device

    for key, value in describe_device().items():
        console.print(f"{key:>16}: {value}")


@app.command()
def train(
    shards: str = typer.Option(..., "--shards", help="Shard set: a folder or a URL (http://, s3://, file://)."),
    out: Path = typer.Option(..., "--out", help="Run folder (e.g. runs/NAME): checkpoints, metrics, plot."),
    model: str | None = typer.Option(None, "--model", help="Model name (default tofg-gat)."),
    model_config: str | None = typer.Option(None, "--model-config",
                                            help="""JSON of model settings over its defaults: '{"hidden": 64}'."""),
    epochs: int | None = typer.Option(None, "--epochs", help="Epochs (default 60, the paper's)."),
    lr: float | None = typer.Option(None, "--lr", help="Adam learning rate (default 1e-5)."),
    batch_size: int | None = typer.Option(None, "--batch-size", help="Samples per step and rank (default 3)."),
    seed: int | None = typer.Option(None, "--seed", help="Initial weights and data order (default 0)."),
    heading_weight: float | None = typer.Option(None, "--heading-weight",
                                                   help="Weight of the heading term of the loss (default 1)."),
    workers: int | None = typer.Option(None, "--workers", help="DataLoader workers per rank (default 2)."),
    buffer_size: int | None = typer.Option(None, "--buffer-size", help="Shuffle buffer, samples (default 256)."),
    device: str = typer.Option("auto", "--device", help="auto (CUDA if available), cpu or cuda."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last.pt."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Cache of downloaded shards."),
) -> None:
    """Train a model on TOFG shards, by the paper's protocol unless overridden.

    Writes last.pt (every epoch), best.pt (lowest validation loss), metrics.jsonl and loss.png to
    --out, and evaluates best.pt on the test split at the end. Ctrl-C or SIGTERM: the step in
    progress finishes, last.pt is saved, and --resume continues exactly there. Multi-process:
    torchrun --nproc_per_node N -m tofg_model.train with these options (gloo on CPU, nccl on CUDA).
    """
    from tofg_model.train import TrainingInterrupted, run_config, train as run_training

    given: dict[str, Any] = {k: v for k, v in {
        "model": model, "epochs": epochs, "lr": lr, "batch_size": batch_size, "seed": seed,
        "heading_weight": heading_weight, "workers": workers, "buffer_size": buffer_size}.items() if v is not None}
    try:
        if model_config is not None:
            given["model_config"] = json.loads(model_config)
        config = run_config(out, given, resume)
        run_training(shards, out, config, resume=resume, device=device, cache_dir=cache_dir, console=console)
    except TrainingInterrupted as stopped:
        if os.environ.get("RANK", "0") == "0":  # under torchrun every rank stops; one says so
            console.print(f"[yellow]{escape(str(stopped))}[/yellow]")
        raise typer.Exit(130) from None
    except (ValueError, OSError) as exc:  # bad settings, shards, checkpoints (all ValueErrors), missing files
        _error(exc)
        raise typer.Exit(2) from None


@app.command()
def evaluate(
    shards: str = typer.Option(..., "--shards", help="Shard set: a folder or a URL."),
    checkpoint: Path = typer.Option(..., "--checkpoint", help="A checkpoint, e.g. runs/NAME/best.pt."),
    split: str = typer.Option("test", "--split", help="Split to evaluate."),
    batch_size: int | None = typer.Option(None, "--batch-size", help="Samples per batch (default: the training one)."),
    workers: int = typer.Option(0, "--workers", help="DataLoader workers."),
    device: str = typer.Option("auto", "--device", help="auto (CUDA if available), cpu or cuda."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Cache of downloaded shards."),
) -> None:
    """Evaluate a checkpoint on a split: ADE, FDE (m), AHE, FHE (rad).

    Prints a table and writes <checkpoint dir>/eval-<split>.json. Shards built with another TOFG
    config than the checkpoint's model was trained on are refused, naming the differing fields.
    """
    from tofg_model.evaluate import evaluate_checkpoint, metrics_table

    try:
        result = evaluate_checkpoint(checkpoint, shards, split, device=device, batch_size=batch_size,
                                     workers=workers, cache_dir=cache_dir)
    except (ValueError, OSError) as exc:
        _error(exc)
        raise typer.Exit(2) from None
    console.print(metrics_table(result, f"{checkpoint} on {split}"))
    console.print(f"written: {checkpoint.parent / f'eval-{split}.json'}")


@app.command()
def compare(
    shards: str = typer.Option(..., "--shards", help="Shard set: a folder or a URL."),
    out: Path = typer.Option(Path("report"), "--out", help="Report folder: compare.md, compare.json, compare.png, runs/."),
    models: str = typer.Option("all", "--models",
                               help="all (tofg-gat, lanegcn, hivt, mmtransformer, lanegcn-a2a-first), paper (the "
                                    "first four), or a comma list."),
    epochs: int = typer.Option(60, "--epochs", help="Epochs per model (the same budget for all)."),
    lr: float = typer.Option(1e-5, "--lr", help="Adam learning rate."),
    batch_size: int = typer.Option(3, "--batch-size", help="Samples per step."),
    seed: int = typer.Option(0, "--seed", help="Initial weights and data order, the same for every model."),
    split: str = typer.Option("test", "--split", help="Split evaluated (val if the shards have no test split)."),
    model_configs: str | None = typer.Option(None, "--model-configs",
                                             help="""JSON of per-model settings: '{"tofg-gat": {"hidden": 64}}'."""),
    workers: int = typer.Option(0, "--workers", help="DataLoader workers."),
    device: str = typer.Option("auto", "--device", help="auto (CUDA if available), cpu or cuda."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Cache of downloaded shards."),
) -> None:
    """Train and evaluate every model on the same shards, seed and budget, and write the paper's
    tables: Table III (ADE, AHE, FDE, FHE, parameters, training time per epoch, inference time per
    sample, measured side by side) and, on lane-change shards, Table I (LaneGCN's two orders)."""
    from tofg_model.compare import CompareConfig, compare as run_compare, parse_models

    try:
        config = CompareConfig(models=parse_models(models), epochs=epochs, lr=lr, batch_size=batch_size, seed=seed,
                               workers=workers, split=split,
                               model_configs=json.loads(model_configs) if model_configs else {})
        report = run_compare(shards, out, config, device=device, cache_dir=cache_dir, console=console)
    except (ValueError, OSError) as exc:
        _error(exc)
        raise typer.Exit(2) from None
    console.print(report.markdown.read_text(encoding="utf-8"))
    console.print(f"written: {report.markdown}, {report.json}, {report.picture}")


if __name__ == "__main__":
    app()
