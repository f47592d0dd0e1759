"""What both command lines share. Above all their one error boundary: an error the library names
(a ``ValueError`` such as ``ShardFormatError``, ``NuPlanFormatError`` or ``CheckpointError``, or
an ``OSError`` such as a missing file or an output path that is a regular file) that a command
did not handle itself becomes one line, ``error: <file>: <reason>``, and exit code 1; never a
traceback."""

from __future__ import annotations

import json
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from typer.core import TyperGroup

from tofg_data.executors.local import exit_on_sigterm
from tofg_data.shards.shard_set import DEFAULT_CACHE_MAX_BYTES

# what the library raises for bad input or a failed file operation; anything else is a bug and
# keeps its traceback
NAMED_ERRORS = (ValueError, OSError)
CACHE_MAX_GB = DEFAULT_CACHE_MAX_BYTES / 1e9
CACHE_DIR_HELP = ("Cache of downloaded shards and of verified markers (default: ~/.cache/tofg/shards/<hash> for a "
                  "remote set; none for a local folder, which is read in place and never written to).")
CACHE_MAX_HELP = ("Largest size of the cache of downloaded shards, in GB (1e9 bytes): a download that would take "
                  "it past this is refused before it starts, and no download may exceed it.")


def print_error(console: Console, message: object) -> None:
    """An error line; the message is printed as text (paths and reasons may hold brackets)."""
    console.print(f"[red]error:[/red] {escape(describe(message))}")


def describe(error: object) -> str:
    """An error as one line naming the file: an ``OSError`` of a file as ``<file>: <reason>``
    (its own text reads ``[Errno 17] File exists: 'x'``)."""
    if isinstance(error, OSError) and error.filename is not None and error.strerror:
        names = [str(error.filename)] + ([str(error.filename2)] if error.filename2 is not None else [])
        return f"{' -> '.join(names)}: {error.strerror}"
    return str(error)


def json_object(option: str, text: str) -> dict[str, Any]:
    """The JSON object given to ``option``; ``ValueError`` naming the option otherwise."""
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"{option}: not JSON ({exc})") from None
    if not isinstance(value, dict):
        raise ValueError(f"{option}: {text!r} is not a JSON object of settings, e.g. '{{\"hidden\": 64}}'")
    return value


def cache_max_bytes(console: Console, gb: float) -> int:
    """``--cache-max-gb`` in bytes; exit code 2 unless it is > 0."""
    if not gb > 0:
        print_error(console, f"--cache-max-gb is {gb}; it must be > 0")
        raise typer.Exit(2)
    return int(gb * 1e9)


def error_boundary(console: Console) -> type[TyperGroup]:
    """A Typer group class whose commands' ``NAMED_ERRORS`` are printed to ``console`` as one
    line, with exit code 1, and which stop their workers and children on SIGTERM (exit code 143)."""

    class ErrorBoundary(TyperGroup):
        def invoke(self, ctx: typer.Context) -> Any:
            exit_on_sigterm()
            try:
                return super().invoke(ctx)
            except NAMED_ERRORS as exc:
                print_error(console, exc)
                raise typer.Exit(1) from None

    return ErrorBoundary
