"""What both command lines share. Above all their one error boundary: ``ERRORS`` decides, for an
error a command did not handle itself, its exit code and its one line on stderr,
``error: <file or flag>: <reason>``; never a traceback. An error of another type is a bug and
keeps its traceback.

Every numeric flag declares its valid range with both ``min`` and ``max`` (Typer then refuses NaN,
infinities, huge values and wrong types itself, as a usage error naming the flag, exit code 2);
tests/test_cli_sweep.py holds every flag to that."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.text import Text
from typer.core import TyperGroup

from tofg_data.executors.local import exit_on_sigterm
from tofg_data.shards.shard_set import DEFAULT_CACHE_MAX_BYTES

CACHE_MAX_GB = DEFAULT_CACHE_MAX_BYTES / 1e9
# --cache-max-gb: from one byte to a petabyte
CACHE_MAX_GB_RANGE = {"min": 1e-9, "max": 1e6}
# --seed: what numpy's and torch's seeding accept
SEED_RANGE = {"min": 0, "max": 2**32 - 1}
# --workers and other counts of processes or threads: more than any machine runs
WORKERS_MAX = 1024
CACHE_DIR_HELP = ("Cache of downloaded shards and of verified markers (default: ~/.cache/tofg/shards/<hash> for a "
                  "remote set; none for a local folder, which is read in place and never written to).")
CACHE_MAX_HELP = ("Largest size of the cache of downloaded shards, in GB (1e9 bytes): a download that would take "
                  "it past this is refused before it starts, and no download may exceed it.")
# stderr, never wrapped: a log or a script reads an error as one line
_errors = Console(stderr=True, soft_wrap=True, highlight=False)


class OptionError(ValueError):
    """A flag's value (or a combination of flags) that the command refuses: exit code 2, as Click's
    own usage errors."""

    def __init__(self, option: str, reason: str) -> None:
        super().__init__(f"{option}: {reason}")
        self.option = option


def describe(error: object) -> str:
    """An error as one line naming the file: an ``OSError`` of a file as ``<file>: <reason>``
    (its own text reads ``[Errno 17] File exists: 'x'``); a message of several lines joined."""
    if isinstance(error, OSError) and error.filename is not None and error.strerror:
        names = [str(error.filename)] + ([str(error.filename2)] if error.filename2 is not None else [])
        text = f"{' -> '.join(names)}: {error.strerror}"
    else:
        text = str(error)
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def _stage_failed(error: Any) -> str:
    """A ``subprocess.CalledProcessError`` of a reproduce stage: which command, and how to go on."""
    return f"stage failed (exit {error.returncode}): {' '.join(map(str, error.cmd))}; rerun to resume"


# The one table: the first type an error is an instance of decides its exit code and its line.
# 2: the input was refused before the work it asked for (a flag's value, or the content of a file
# named on the command line: shards, checkpoints, configs, scenes, logs; all ValueErrors), or a
# named file is not there. 1: the work ran and failed on the way (a file operation, a download, a
# full disk, a stage of reproduce). Commands that report a result with problems (verify, build,
# ingest) exit 1 themselves; an interrupted run exits 128 + the signal (130 Ctrl-C, 143 SIGTERM).
ERRORS: tuple[tuple[type[BaseException], int, Callable[[BaseException], str]], ...] = (
    (subprocess.CalledProcessError, 1, _stage_failed),
    (FileNotFoundError, 2, describe),
    (ValueError, 2, describe),
    (OSError, 1, describe),
)


def print_error(message: object) -> None:
    """One error line on stderr: ``error: <message>`` (the message is text: paths and reasons may
    hold brackets)."""
    _errors.print(Text.assemble(("error:", "red"), " ", describe(message)))


def json_object(option: str, text: str) -> dict[str, Any]:
    """The JSON object given to ``option``; ``OptionError`` naming the option otherwise."""
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise OptionError(option, f"not JSON ({exc})") from None
    if not isinstance(value, dict):
        raise OptionError(option, f"{text!r} is not a JSON object of settings, e.g. '{{\"hidden\": 64}}'")
    return value


def int_list(option: str, text: str, *, low: int, high: int) -> tuple[int, ...]:
    """A comma list of ints in ``[low, high]`` given to ``option`` (e.g. ``--seeds 0,1,2``);
    ``OptionError`` naming the option otherwise."""
    items = [item.strip() for item in text.split(",")]
    try:
        values = tuple(int(item) for item in items)
    except ValueError:
        raise OptionError(option, f"{text!r} is not a comma list of integers, e.g. '0,1,2'") from None
    bad = [v for v in values if not low <= v <= high]
    if bad:
        raise OptionError(option, f"{bad[0]} is not in [{low}, {high}]")
    return values


def png_path(option: str, path: Path) -> Path:
    """The PNG file ``option`` names: refused (``OptionError``) if it is a folder or has no .png
    suffix, since matplotlib would add one and write another file than the one named."""
    if path.is_dir() or path.suffix.lower() != ".png":
        raise OptionError(option, f"{path} is {'a folder' if path.is_dir() else 'not a .png file name'}; "
                                  "name the picture to write, e.g. out/picture.png")
    return path


def cache_max_bytes(gb: float) -> int:
    """``--cache-max-gb`` in bytes (its range, ``CACHE_MAX_GB_RANGE``, is checked by Typer)."""
    return int(gb * 1e9)


def unwrapped(text: str) -> str:
    """``text`` with each paragraph on one line. Typer keeps a docstring's line breaks after its
    first paragraph, and Rich then wraps each of those lines again to the terminal's width, which
    leaves every other line a word or two long in an 80-column --help."""
    return "\n\n".join(" ".join(paragraph.split()) for paragraph in inspect.cleandoc(text).split("\n\n"))


class ErrorBoundary(TyperGroup):
    """The Typer group class of both apps: its commands' errors that ``ERRORS`` names end as one
    line on stderr with that exit code; and its usage errors are one line too where stderr is not
    a terminal; and SIGTERM stops the command's workers and children (exit code 143). Its
    commands' help is reflowed (``unwrapped``) to the width --help is printed at."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        for command in self.commands.values():
            if command.help:
                command.help = unwrapped(command.help)

    def main(self, *args: Any, **kwargs: Any) -> Any:
        if not sys.stderr.isatty():  # Click's plain usage errors: one line, not a box wrapped to 80 columns
            self.rich_markup_mode = None
        return super().main(*args, **kwargs)

    def invoke(self, ctx: typer.Context) -> Any:
        exit_on_sigterm()
        try:
            return super().invoke(ctx)
        except tuple(kind for kind, _, _ in ERRORS) as error:
            code, line = next((code, line) for kind, code, line in ERRORS if isinstance(error, kind))
            print_error(line(error))
            raise typer.Exit(code) from None
