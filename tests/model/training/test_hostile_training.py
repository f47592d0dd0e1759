"""Issue 25 cases 10, 11 and 12 for training, evaluation and compare: a run whose validation loss is
never finite fails; NaN weights write valid JSON; a full disk names the file and leaves no partial
checkpoint; compare refuses a split the set lacks, a typo'd model in --model-configs and seeds that
are not integers; an edge kernel that cannot run here is named before anything runs."""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from tofg_cli.model import app
from tests.model.test_checkpoint_safety import honest
from tests.model.data.test_dataset import world_sample, write_shard_set
from tofg_model.training import train as train_module
from tofg_model.checkpoint import save_checkpoint

REPO = Path(__file__).resolve().parents[3]
TINY = {"hidden": 8, "embed_layers": 2, "embed_hidden": 8, "graph_layers": 1, "decoder_layers": 2,
        "decoder_hidden": 8}
LAYOUT = {"train": [4, 4], "val": [3], "test": [3]}


@pytest.fixture(scope="module")
def shard_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("hostile") / "shards"
    write_shard_set(root, LAYOUT, lambda i: world_sample(1.0 + 0.5 * (i % 4)))
    return root


def run_train(shard_root: Path, out: Path, *extra: str):
    return CliRunner().invoke(app, ["train", "--shards", str(shard_root), "--out", str(out), "--epochs", "1",
                                    "--lr", "1e-3", "--workers", "0", "--batch-size", "4", "--model-config",
                                    json.dumps(TINY), "--device", "cpu", *extra])


def one_error_line(result) -> str:
    """The command's stderr, which must be one ``error:`` line and no traceback."""
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in result.output, result.output
    return lines[0]


def test_a_run_whose_validation_loss_is_never_finite_fails(shard_root, tmp_path, monkeypatch):
    """It ended "best epoch 0 (val loss inf)" with exit 0 and no best.pt."""
    evaluate = train_module.run_evaluation
    monkeypatch.setattr(train_module, "run_evaluation",
                        lambda *a, **k: dataclasses.replace(evaluate(*a, **k), loss=math.nan))
    result = run_train(shard_root, tmp_path / "run")
    assert result.exit_code == 2, result.output
    line = one_error_line(result)
    assert line.startswith(f"error: {tmp_path / 'run'}: the validation loss was not finite in any of 1 epochs")
    assert "no best.pt was written" in line and not (tmp_path / "run" / "best.pt").exists()
    record = json.loads((tmp_path / "run" / "metrics.jsonl").read_text())
    assert record["val_loss"] is None  # JSON has no NaN: null, never the literal NaN


@pytest.mark.parametrize("failure", [OSError(errno.ENOSPC, "No space left on device"),
                                     RuntimeError("PytorchStreamWriter failed writing file data/0: file write failed")])
def test_a_full_disk_during_training_names_the_file_and_leaves_no_partial_checkpoint(shard_root, tmp_path,
                                                                                    monkeypatch, failure):
    def full_disk(obj, path):
        Path(path).write_bytes(b"half a checkpoint")
        raise failure

    monkeypatch.setattr(torch, "save", full_disk)
    result = run_train(shard_root, tmp_path / "run")
    last = tmp_path / "run" / "last.pt"
    line = one_error_line(result)
    assert result.exit_code == 1 and line.startswith(f"error: {tmp_path / 'run'}/"), line
    assert ("No space left on device" if isinstance(failure, OSError) else "cannot write the checkpoint") in line
    assert not last.exists() and not [p for p in (tmp_path / "run").iterdir() if p.name.endswith(".pt")]
    assert not [p for p in (tmp_path / "run").iterdir() if ".tmp-" in p.name]


def test_nan_weights_evaluate_to_valid_json(shard_root, tmp_path):
    """A checkpoint of all-NaN weights wrote the literal NaN into eval-test.json."""
    checkpoint = honest()
    checkpoint["model"]["state"] = {k: torch.full_like(v, math.nan) for k, v in checkpoint["model"]["state"].items()}
    checkpoint["data"]["tofg"] = json.loads((shard_root / "manifest.json").read_text())["config"]["tofg"]
    save_checkpoint(tmp_path / "nan.pt", checkpoint)
    result = CliRunner().invoke(app, ["evaluate", "--shards", str(shard_root), "--checkpoint", str(tmp_path / "nan.pt"),
                                      "--workers", "0", "--device", "cpu", "--out", str(tmp_path / "eval-test.json")])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "eval-test.json").read_text()
    record = json.loads(text, parse_constant=lambda word: pytest.fail(f"{word} in eval-test.json"))
    assert record["loss"] is None and record["ade"] is None and record["samples"] == 3


def test_no_json_is_written_with_nan_anywhere():
    """Every JSON file goes through atomic_files.json_text (or allow_nan=False)."""
    offenders = []
    for path in [*(REPO / "tofg_data").rglob("*.py"), *(REPO / "tofg_model").rglob("*.py")]:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if "json.dumps(" in line and "allow_nan=False" not in line and path.name != "atomic_files.py":
                offenders.append(f"{path.relative_to(REPO)}:{number}")
    assert offenders == [], offenders


@pytest.mark.parametrize("args, message", [
    (["--split", "nope"], "has no split 'nope' to evaluate (splits: test, train, val)"),
    (["--model-configs", '{"tofg-gta": {"hidden": 8}}'],
     "--model-configs: names tofg-gta, not among the models compared (tofg-gat)"),
    (["--seeds", "a"], "--seeds: 'a' is not a comma list of integers, e.g. '0,1,2'"),
    (["--seeds", "0,-1"], "--seeds: -1 is not in [0, 4294967295]"),
])
def test_compare_refuses_what_it_would_have_ignored(shard_root, tmp_path, args, message):
    result = CliRunner().invoke(app, ["compare", "--shards", str(shard_root), "--out", str(tmp_path / "report"),
                                      "--models", "tofg-gat", "--budget", "smoke", "--device", "cpu", *args])
    assert result.exit_code == 2, result.output
    assert message in one_error_line(result)
    assert not (tmp_path / "report" / "runs").exists()  # refused before anything was trained


def test_compare_says_how_to_continue_after_an_interrupt(shard_root, tmp_path, monkeypatch):
    """compare takes no --resume: its interrupt message says to run it again."""
    def stopped(*args, **kwargs):
        raise train_module.TrainingInterrupted(tmp_path / "last.pt", 0, 2)

    monkeypatch.setattr("tofg_model.experiments.compare.train", stopped)
    result = CliRunner().invoke(app, ["compare", "--shards", str(shard_root), "--out", str(tmp_path / "report"),
                                      "--models", "tofg-gat", "--budget", "smoke", "--device", "cpu"])
    text = " ".join(result.output.split())
    assert result.exit_code == 130 and "run the same compare again to resume" in text and "--resume" not in text


def test_a_run_stopped_by_sigterm_exits_143(shard_root, tmp_path, monkeypatch):
    """What a batch scheduler sends: 128 + 15, as every other command, after last.pt is saved."""
    def stopped(*args, **kwargs):
        raise train_module.TrainingInterrupted(tmp_path / "last.pt", 0, 2, signal.SIGTERM)

    monkeypatch.setattr("tofg_model.experiments.compare.train", stopped)
    monkeypatch.setattr("tofg_model.training.train.train", stopped)
    compare = CliRunner().invoke(app, ["compare", "--shards", str(shard_root), "--out", str(tmp_path / "report"),
                                       "--models", "tofg-gat", "--budget", "smoke", "--device", "cpu"])
    assert compare.exit_code == 143, compare.output
    trained = CliRunner().invoke(app, ["train", "--shards", str(shard_root), "--out", str(tmp_path / "run"),
                                       "--budget", "smoke", "--device", "cpu"])
    assert trained.exit_code == 143 and "continue with --resume" in " ".join(trained.output.split())


def test_a_fused_edge_kernel_without_a_compiler_is_named(tmp_path):
    """A checkpoint asking for edge_kernel 'fused' where no C compiler is: one line, before any batch."""
    checkpoint = honest()
    checkpoint["model"]["config"]["edge_kernel"] = "fused"
    save_checkpoint(tmp_path / "fused.pt", checkpoint)
    env = {**os.environ, "CC": "/nonexistent", "TOFG_KERNEL_DIR": str(tmp_path / "kernels")}
    done = subprocess.run([sys.executable, "-m", "tofg_cli.model", "evaluate", "--shards", str(tmp_path),
                           "--checkpoint", str(tmp_path / "fused.pt")], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert done.stderr.startswith(f"error: {tmp_path / 'fused.pt'}: model 'tofg-gat': edge_kernel 'fused' cannot "
                                  "run here: no C compiler ('/nonexistent' not found; set CC)"), done.stderr


def test_a_metrics_file_that_is_not_json_lines_is_named(tmp_path):
    """A non-JSON metrics.jsonl named no file; a null (a NaN written as JSON) reads back as NaN."""
    path = tmp_path / "metrics.jsonl"
    line = '{"epoch": 1, "train_loss": 1.0, "val_loss": null, "val_ade": 1.0, "val_fde": 2.0, "seconds": 3.0}'
    path.write_text(f"{line}\n\n{{oops\n")
    with pytest.raises(ValueError, match=rf"^{path}: line 3: not JSON \("):
        train_module.read_metrics(path)
    path.write_text(f"{line}\n[1]\n")
    with pytest.raises(ValueError, match=rf"^{path}: line 2: not a JSON object of an epoch's metrics$"):
        train_module.read_metrics(path)
    path.write_text(f"{line}\n")
    [record] = train_module.read_metrics(path)
    assert record["epoch"] == 1 and math.isnan(record["val_loss"])
