"""Issue 25's sweep of every numeric flag of every command: NaN, infinity, -1, 0, a huge value and a
word, wherever the flag's declared range does not admit them, end in a usage error naming the
flag (exit code 2, no traceback) before any work, in bounded time and memory. The flags are read
from the Typer apps, so a new flag is swept as soon as it exists; and every numeric flag must
declare its range (``min`` and ``max``), which is what makes Typer refuse NaN and infinities."""

from __future__ import annotations

import math
import time
import tracemalloc

import pytest
import typer
from typer.testing import CliRunner

from tofg_cli.data import app as data_app
from tofg_cli.model import app as model_app

APPS = {"tofg-data": data_app, "tofg-model": model_app}
VALUES = ("nan", "inf", "-inf", "-1", "0", "1e20", "a")
SECONDS = 5.0  # a refused flag costs nothing but parsing
PEAK_BYTES = 64 << 20


def numeric_flags() -> list[tuple[str, str, object]]:
    """(app, command, parameter) of every int or float option of every command."""
    found = []
    for app_name, app in APPS.items():
        for command_name, command in typer.main.get_command(app).commands.items():
            for param in command.params:
                if param.type_descriptor.annotation in (int, float) and param.opts[0].startswith("--"):
                    found.append((app_name, command_name, param))
    return found


def admitted(param, text: str) -> bool:
    """Whether ``text`` is a value the flag declares valid (so not something to refuse)."""
    try:
        value = float(text)
    except ValueError:
        return False
    if not math.isfinite(value) or (param.type_descriptor.annotation is int and value != int(value)):
        return False
    return param.min <= value <= param.max


FLAGS = numeric_flags()


def test_the_sweep_sees_the_flags_it_should():
    """The enumeration is not empty by accident: the flags the issue names are in it."""
    names = {(command, param.opts[0]) for _, command, param in FLAGS}
    assert {("train", "--lr"), ("train", "--seed"), ("compare", "--batch-size"), ("build", "--shard-size-mb"),
            ("simulate", "--duration-s"), ("simulate", "--replan-s"), ("mine", "--spacing-s"),
            ("mine", "--anchors-per-change"), ("mine", "--anchor-offset-s"), ("verify", "--cache-max-gb"),
            ("inspect", "--cache-max-gb"), ("card", "--cache-max-gb"), ("train", "--cache-max-gb"),
            ("evaluate", "--cache-max-gb"), ("compare", "--cache-max-gb"), ("attention", "--cache-max-gb"),
            ("reproduce", "--workers")} <= names
    assert len(FLAGS) >= 50


@pytest.mark.parametrize("app_name, command, param", FLAGS, ids=[f"{c} {p.opts[0]}" for _, c, p in FLAGS])
def test_every_numeric_flag_declares_its_range(app_name, command, param):
    assert param.min is not None and param.max is not None, f"{app_name} {command} {param.opts[0]}: no min/max"
    assert math.isfinite(param.min) and math.isfinite(param.max) and param.min <= param.max


CASES = [(app_name, command, param, value) for app_name, command, param in FLAGS for value in VALUES
         if param.min is None or param.max is None or not admitted(param, value)]


@pytest.mark.parametrize("app_name, command, param, value", CASES,
                         ids=[f"{c} {p.opts[0]} {v}" for _, c, p, v in CASES])
def test_a_bad_number_is_a_usage_error_naming_the_flag(app_name, command, param, value):
    flag = param.opts[0]
    tracemalloc.start()
    start = time.perf_counter()
    try:
        result = CliRunner().invoke(APPS[app_name], [command, f"{flag}={value}"])
    finally:
        seconds = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    text = " ".join(result.output.split())
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit), text
    assert f"Invalid value for '{flag}'" in text and "Traceback" not in text, text
    assert seconds < SECONDS and peak < PEAK_BYTES, (seconds, peak)
