"""`tofg-model`: training and evaluation on TOFG shards. Thin: parse, call the library, print."""

from __future__ import annotations

import typer
from rich.console import Console

app = typer.Typer(
    help="TOFG models: stream TOFG shards to train and evaluate TOFG-GAT and the baselines.",
    no_args_is_help=True,
    add_completion=False,
)
console = Console()


@app.callback()
def main() -> None:
    """TOFG models: stream TOFG shards to train and evaluate TOFG-GAT and the baselines."""


@app.command()
def device() -> None:
    """Show the torch build, thread count and accelerators this machine offers for training."""
    from tofg_model.device import describe_device

    for key, value in describe_device().items():
        console.print(f"{key:>16}: {value}")


if __name__ == "__main__":
    app()
