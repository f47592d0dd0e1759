"""The demo's two result tables, pinned: ``tofg-model compare`` (Table III) and ``tofg-model
simulate`` (Table IV) on a tiny synthetic world give the same numbers as the golden files in
``golden/`` beside this file, so that code which only moves (issue 24's layout) is shown to
change nothing.

What is compared: ``compare.json``'s rows and ``simulate.json``'s results and summary, every float
rounded to 6 decimals, and ``compare.md`` / ``simulate.md``; wall times, latencies and the hardware
line vary from run to run and machine to machine, so those keys are dropped and the digits of those
table rows masked. Everything runs on one torch thread (``tests/model/conftest.py``) with fixed
seeds, so it is deterministic on one machine; another CPU's float kernels round float32 differently
(seen: a drive's poses moved by 1e-6 m between two x86 machines), so the JSON's numbers match within
``RELATIVE_TOLERANCE`` and a table's printed numbers within one unit of their last digit, while
every key, string, integer and the tables' words match exactly.

To regenerate the golden files (only right in a commit that changes these numbers on purpose, and
says why; a move or a refactor must pass with the files as they are)::

    TOFG_REGENERATE_GOLDEN=1 .venv/bin/python -m pytest -q tests/model/experiments/test_golden_tables.py
"""

from __future__ import annotations

import difflib
import json
import math
import os
import re
from pathlib import Path
from typing import Any

import polars as pl
import pytest
from typer.testing import CliRunner

from tofg_cli.model import app
from tests.model.conftest import TINY_CONFIGS
from tofg_data.dataset.run import BuildConfig, build_shards
from tofg_data.mining.mine import MineConfig, mine, write_scenarios
from tofg_data.tofg.config import preset

GOLDEN = Path(__file__).resolve().parent / "golden"
REGENERATE = os.environ.get("TOFG_REGENERATE_GOLDEN") == "1"
MODELS = ("tofg-gat", "lanegcn")
# keys whose values are times or the machine's name: they differ between runs of the same code
TIMINGS = {"train_s_per_epoch", "inference_ms_per_sample", "elapsed", "wall_s", "build_s", "inference_s",
           "hardware", "replan_latency_s", "simulated_s_per_wall_s"}
# float32 on another CPU: far below any change of the code's numbers that matters, far above the noise
RELATIVE_TOLERANCE = 1e-5
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
# table rows (by a part of their text) whose numbers are times
TIMED_ROWS = ("training s / epoch", "inference ms / sample", "per replan", "simulated s per wall s")


@pytest.fixture(scope="module")
def world(exact_scenes, tmp_path_factory) -> tuple[Path, Path, Path]:
    """(root, shards, scenarios): a dozen random anchors with splits dealt in turn, built into
    fast-preset shards, and every random anchor of the world in the test split for closed loop."""
    root = tmp_path_factory.mktemp("golden")
    table = mine(exact_scenes, MineConfig(kind="random", spacing_s=3.0, seed=2)).scenarios
    dealt = table.head(12).with_columns(
        pl.Series("split", [("train", "train", "val", "test")[i % 4] for i in range(12)]))
    write_scenarios(dealt, root / "dealt.parquet")
    build_shards(exact_scenes, root / "dealt.parquet", root / "shards", BuildConfig(tofg=preset("fast")))
    write_scenarios(table.with_columns(pl.lit("test").alias("split")), root / "random.parquet")
    return root, root / "shards", root / "random.parquet"


@pytest.fixture(scope="module")
def compared(world) -> Path:
    root, shards, _ = world
    out = root / "compare"
    result = CliRunner().invoke(app, ["compare", "--shards", str(shards), "--out", str(out),
                                      "--models", ",".join(MODELS), "--budget", "smoke", "--epochs", "1",
                                      "--seeds", "0", "--model-configs", json.dumps({m: TINY_CONFIGS[m] for m in MODELS}),
                                      "--device", "cpu", "--cache-dir", str(root / "cache")])
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def simulated(world, exact_scenes, compared) -> Path:
    """The compare run's TOFG-GAT checkpoint beside the expert, constant velocity and IDM."""
    root, _, scenarios = world
    out = root / "simulate"
    result = CliRunner().invoke(app, ["simulate", "--scenes", str(exact_scenes), "--scenarios", str(scenarios),
                                      "--split", "test", "--checkpoint", str(compared / "runs/tofg-gat/seed-0/best.pt"),
                                      "--planners", "expert,constant-velocity,idm", "--num", "2",
                                      "--duration-s", "4", "--seed", "0", "--workers", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def _stable(value: Any, tmp: str) -> Any:
    """``value`` without its timing keys, floats rounded, temporary paths replaced by ``<tmp>``."""
    if isinstance(value, dict):
        return {k: _stable(v, tmp) for k, v in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [_stable(v, tmp) for v in value]
    if isinstance(value, float):
        return round(value, 6)
    if isinstance(value, str):
        return value.replace(tmp, "<tmp>")
    return value


def _stable_markdown(text: str, tmp: str) -> str:
    """``text`` with temporary paths replaced and the digits of timing rows masked; the "Training"
    and "Speed" tables and the TOFG-GAT time ratios are wall times too."""
    lines, timed = [], False
    for line in text.replace(tmp, "<tmp>").splitlines():
        if line.startswith("## ") or line.startswith("TOFG-GAT relative"):
            timed = line in ("## Training", "## Speed") or line.startswith("TOFG-GAT relative")
        if timed or any(row in line for row in TIMED_ROWS):
            line = re.sub(r"\d+", "#", line)  # a time's number of digits varies too
        lines.append(line)
    return "\n".join(lines) + "\n"


def _json_mismatch(golden: Any, now: Any, where: str = "") -> str | None:
    """Where ``now`` differs from ``golden`` beyond float noise (None where it does not)."""
    if isinstance(golden, float) or isinstance(now, float):
        same = (isinstance(golden, (int, float)) and isinstance(now, (int, float))
                and math.isclose(golden, now, rel_tol=RELATIVE_TOLERANCE, abs_tol=RELATIVE_TOLERANCE))
        return None if same else f"{where}: {golden!r} -> {now!r}"
    if isinstance(golden, dict) and isinstance(now, dict):
        if golden.keys() != now.keys():
            return f"{where}: keys {sorted(golden.keys() ^ now.keys())} added or lost"
        return next((m for k in golden if (m := _json_mismatch(golden[k], now[k], f"{where}.{k}"))), None)
    if isinstance(golden, list) and isinstance(now, list):
        if len(golden) != len(now):
            return f"{where}: {len(golden)} items -> {len(now)}"
        return next((m for i, (g, n) in enumerate(zip(golden, now)) if (m := _json_mismatch(g, n, f"{where}[{i}]"))),
                    None)
    return None if golden == now else f"{where}: {golden!r} -> {now!r}"


def _table_mismatch(golden: str, now: str) -> str | None:
    """The first line where ``now``'s words differ from ``golden``'s, or a printed number by more than
    one unit of its last digit (None where none does)."""
    if len(golden.splitlines()) != len(now.splitlines()):
        return "the number of lines differs"
    for g_line, n_line in zip(golden.splitlines(), now.splitlines()):
        g_numbers, n_numbers = NUMBER.findall(g_line), NUMBER.findall(n_line)
        if NUMBER.sub("#", g_line) != NUMBER.sub("#", n_line) or len(g_numbers) != len(n_numbers):
            return f"{g_line!r} -> {n_line!r}"
        for g, n in zip(g_numbers, n_numbers):
            decimals = len(g.partition(".")[2])  # a count (no decimals) must match exactly
            unit = abs(float(g)) * RELATIVE_TOLERANCE if "e" in g else (10.0 ** -decimals if decimals else 0.0)
            if abs(float(g) - float(n)) > unit * 1.001:
                return f"{g_line!r} -> {n_line!r}"
    return None


def _check(name: str, text: str) -> None:
    path = GOLDEN / name
    if REGENERATE:
        GOLDEN.mkdir(exist_ok=True)
        path.write_text(text, encoding="utf-8")
    assert path.is_file(), f"{path} missing: TOFG_REGENERATE_GOLDEN=1 writes it"
    golden = path.read_text(encoding="utf-8")
    if name.endswith(".json"):
        mismatch = _json_mismatch(json.loads(golden), json.loads(text))
    else:
        mismatch = _table_mismatch(golden, text)
    diff = "".join(list(difflib.unified_diff(golden.splitlines(True), text.splitlines(True), "golden", "now"))[:60])
    assert mismatch is None, f"{name} differs from the golden file at {mismatch}:\n{diff}"


def _json(value: Any) -> str:
    return json.dumps(value, indent=1, sort_keys=True) + "\n"


def test_compare_gives_the_golden_table(world, compared) -> None:
    tmp = str(world[0])
    record = json.loads((compared / "compare.json").read_text(encoding="utf-8"))
    _check("compare.json", _json(_stable({k: record[k] for k in ("split", "kinds", "rows", "table_i")}, tmp)))
    _check("compare.md", _stable_markdown((compared / "compare.md").read_text(encoding="utf-8"), tmp))


def test_simulate_gives_the_golden_table(world, simulated) -> None:
    tmp = str(world[0])
    record = json.loads((simulated / "simulate.json").read_text(encoding="utf-8"))
    _check("simulate.json", _json(_stable({k: record[k] for k in ("planners", "results", "summary")}, tmp)))
    _check("simulate.md", _stable_markdown((simulated / "simulate.md").read_text(encoding="utf-8"), tmp))


def test_the_golden_comparison_forgives_float_noise_and_nothing_more() -> None:
    golden = {"x": [7.390302, 1.0], "n": 3, "label": "tofg-gat"}
    assert _json_mismatch(golden, {"x": [7.390303, 1.0], "n": 3, "label": "tofg-gat"}) is None
    assert _json_mismatch(golden, {"x": [7.3905, 1.0], "n": 3, "label": "tofg-gat"}) == ".x[0]: 7.390302 -> 7.3905"
    assert _json_mismatch(golden, {"x": [7.390302, 1.0], "n": 4, "label": "tofg-gat"}) == ".n: 3 -> 4"
    assert _json_mismatch(golden, {"x": [7.390302], "n": 3, "label": "tofg-gat"}) == ".x: 2 items -> 1"
    table = "| score | 0.412 | 12 drives |\n"
    assert _table_mismatch(table, "| score | 0.413 | 12 drives |\n") is None
    assert _table_mismatch(table, "| score | 0.414 | 12 drives |\n") is not None
    assert _table_mismatch(table, "| score | 0.412 | 13 drives |\n") is not None
    assert _table_mismatch(table, "| Score | 0.412 | 12 drives |\n") is not None
