"""The two installs of one pyproject.toml, each run with the other side's packages gone: the data
side (``tofg[data]``) runs synth -> ingest -> mine -> split -> build -> verify -> inspect -> card without torch,
and the model side (``tofg[model]``) trains and evaluates on the shards it built without pyarrow,
polars, shapely, pyproj, ADBC or matplotlib.

"Gone" is made exact: each run's Python starts with ``-S`` (no site-packages, no .pth files) on a
folder of links to this environment's installed packages minus the top-level packages of the
other extra's distributions (read from pyproject.toml), so an import of one fails as it would on a
machine without it."""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXTRAS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
TINY = {"hidden": 16, "heads": 2, "embed_hidden": 16, "decoder_hidden": 16}


def top_level_packages(extra: str) -> set[str]:
    """The importable top-level names of the distributions an extra asks for."""
    wanted = {re.split(r"[<>=!~\[; ]", req, maxsplit=1)[0].lower().replace("_", "-") for req in EXTRAS[extra]}
    return {top for top, dists in importlib.metadata.packages_distributions().items()
            if any(d.lower().replace("_", "-") in wanted for d in dists)}


def environment_without(tmp_path: Path, extra: str) -> tuple[Path, set[str]]:
    """A folder linking every installed package except those of ``extra``, and the names left out."""
    gone = top_level_packages(extra)
    assert gone, extra
    view = tmp_path / f"site-without-{extra}"
    view.mkdir()
    for entry in Path(sysconfig.get_paths()["purelib"]).iterdir():
        name = entry.name.split(".")[0] if entry.suffix in (".py", ".pth") else entry.name
        if name in gone or entry.suffix == ".pth":
            continue
        (view / entry.name).symlink_to(entry)
    return view, gone


def run_cli(view: Path, gone: set[str], app: str, *args: str) -> subprocess.CompletedProcess:
    """``tofg-data`` / ``tofg-model`` (``app``: data or model) with only ``view``'s packages, after
    checking that none of ``gone`` can be imported."""
    program = (f"import importlib.util, sys\n"
               f"present = [n for n in {sorted(gone)!r} if importlib.util.find_spec(n) is not None]\n"
               f"assert not present, present\n"
               f"from tofg_cli.{app} import app\n"
               f"app(sys.argv[1:], prog_name='tofg-{app}')\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONPATH"] = f"{view}{os.pathsep}{REPO}"
    result = subprocess.run([sys.executable, "-S", "-c", program, *args], cwd=REPO, env=env, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, f"tofg-{app} {' '.join(args)}:\n{result.stdout}\n{result.stderr}"
    return result


@pytest.mark.parametrize("extra", ["data", "model"])
def test_the_extras_are_what_each_side_leaves_out(extra):
    gone = top_level_packages(extra)
    expected = {"data": {"pyarrow", "polars", "shapely", "pyproj", "adbc_driver_sqlite", "matplotlib"},
                "model": {"torch"}}[extra]
    assert expected <= gone


def test_data_side_builds_without_torch_and_model_side_trains_without_the_etl(tmp_path):
    no_torch = environment_without(tmp_path, "model")
    world, scenes, table, shards = (tmp_path / n for n in ("world", "scenes", "changes.parquet", "shards"))
    data = [
        ("synth", str(world), "--logs", "2", "--duration-s", "40", "--seed", "3"),
        ("ingest", str(world / "nuplan-v1.1" / "splits" / "mini"), "--maps", str(world / "maps"), "--out", str(scenes)),
        ("mine", str(scenes), "--kind", "random", "--out", str(table)),
        ("split", str(table), "--ratios", "0.5,0.25,0.25", "--seed", "0"),
        ("build", str(scenes), str(table), "--out", str(shards), "--preset", "fast"),
        ("verify", str(shards)),
        ("inspect", str(shards)),
        ("card", str(shards), "--scenes", str(scenes)),
    ]
    for args in data:
        run_cli(*no_torch, "data", *args)
    assert json.loads((shards / "manifest.json").read_text())["shards"] and (shards / "README.md").exists()

    no_etl = environment_without(tmp_path, "data")
    run = tmp_path / "run"
    trained = run_cli(*no_etl, "model", "train", "--shards", str(shards), "--out", str(run), "--epochs", "1",
                      "--batch-size", "4", "--model-config", json.dumps(TINY), "--device", "cpu")
    assert (run / "best.pt").exists() and (run / "metrics.jsonl").exists()
    assert not (run / "loss.png").exists() and "matplotlib is not installed (pip install 'tofg[plots]')" in trained.stdout
    evaluated = run_cli(*no_etl, "model", "evaluate", "--shards", str(shards), "--checkpoint", str(run / "best.pt"),
                        "--split", "val")
    assert "ADE" in evaluated.stdout
