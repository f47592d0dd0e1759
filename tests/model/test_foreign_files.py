"""Other people's files are never replaced (issue 25, case 3): ``train --out`` refuses a folder that
holds files it did not create unless it is resuming its own run; ``evaluate`` writes only to the
``--out`` it is given, checked before the evaluation starts; a foreign ``metrics.jsonl`` line is a
named error, not a traceback. And credentials in a shard set's URL are never saved (case 4)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tofg_cli.model import app
from tests.model.data.test_dataset import world_sample, write_shard_set
from tests.shards.test_shard_set import Server
from tofg_data.output_folders import MARKER
from tofg_model import evaluate as evaluate_module
from tofg_model.checkpoint import load_checkpoint
from tofg_model.training.train import read_metrics

TINY = {"hidden": 8, "embed_layers": 2, "embed_hidden": 8, "graph_layers": 1, "decoder_layers": 2,
        "decoder_hidden": 8}
runner = CliRunner()


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("foreign") / "shards"
    write_shard_set(root, {"train": [4], "val": [2], "test": [2]}, lambda i: world_sample(1.0 + i))
    return root


@pytest.fixture(scope="module")
def run(shards, tmp_path_factory) -> Path:
    """A finished one-epoch run of a tiny TOFG-GAT (ours: train made its folder)."""
    out = tmp_path_factory.mktemp("run") / "run"
    result = runner.invoke(app, ["train", "--shards", str(shards), "--out", str(out), "--epochs", "1", "--workers",
                                 "0", "--model-config", json.dumps(TINY), "--device", "cpu"])
    assert result.exit_code == 0, result.output
    return out


def one_line(result) -> str:
    assert result.exit_code != 0 and "Traceback" not in result.output, result.output
    text = " ".join(result.output.split())
    assert text.startswith("error: ") and text.count("error: ") == 1, text
    return text


def train_args(shards: Path | str, out: Path, *more: str) -> list[str]:
    return ["train", "--shards", str(shards), "--out", str(out), "--epochs", "1", "--workers", "0", "--model-config",
            json.dumps(TINY), "--device", "cpu", *more]


@pytest.mark.parametrize("name", ["best.pt", "loss.png", "eval-test.json", "metrics.jsonl", "notes.txt"])
def test_train_refuses_a_folder_holding_files_it_did_not_create(shards, tmp_path, name):
    out = tmp_path / "theirs"
    out.mkdir()
    (out / name).write_text("someone else's\n")
    text = one_line(runner.invoke(app, train_args(shards, out)))
    assert text == (f"error: {out}: holds files tofg did not create (no {MARKER} marker), so it will not write over "
                    "or delete them; choose a new or empty folder")
    assert sorted(p.name for p in out.iterdir()) == [name] and (out / name).read_text() == "someone else's\n"


def test_train_takes_an_empty_folder_and_marks_it(shards, run, tmp_path):
    assert sorted(p.name for p in run.iterdir()) == sorted([MARKER, "best.pt", "last.pt", "metrics.jsonl",
                                                            "loss.png", "eval-test.json"])
    assert json.loads((run / MARKER).read_text()) == {"created_by": "tofg", "command": "tofg-model train"}


def test_evaluate_writes_only_where_told_and_checks_it_first(shards, run, tmp_path, monkeypatch):
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    result = runner.invoke(app, ["evaluate", "--shards", str(shards), "--checkpoint", str(run / "best.pt"), "--split",
                                 "val", "--device", "cpu"])
    assert result.exit_code == 0, result.output
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # nothing beside the checkpoint
    assert "written" not in result.output

    evaluated = []
    real = evaluate_module.run_evaluation
    monkeypatch.setattr(evaluate_module, "run_evaluation", lambda *a, **k: evaluated.append(1) or real(*a, **k))
    missing = tmp_path / "no" / "eval.json"
    text = one_line(runner.invoke(app, ["evaluate", "--shards", str(shards), "--checkpoint", str(run / "best.pt"),
                                        "--device", "cpu", "--out", str(missing)]))
    assert text == f"error: {missing.parent}: no such folder to write the result into"
    a_file = tmp_path / "file"
    a_file.write_text("x")
    text = one_line(runner.invoke(app, ["evaluate", "--shards", str(shards), "--checkpoint", str(run / "best.pt"),
                                        "--device", "cpu", "--out", str(a_file / "eval.json")]))
    assert text == f"error: {a_file}: no such folder to write the result into"
    assert evaluated == []  # refused before any sample was evaluated

    out = tmp_path / "eval.json"
    result = runner.invoke(app, ["evaluate", "--shards", str(shards), "--checkpoint", str(run / "best.pt"),
                                 "--device", "cpu", "--out", str(out)])
    assert result.exit_code == 0 and evaluated == [1], result.output
    assert json.loads(out.read_text())["samples"] == 2 and f"written: {out}" in result.output


@pytest.mark.parametrize(("line", "why"), [
    ("not json", "not JSON (Expecting value: line 1 column 1 (char 0))"),
    ("[1, 2]", "not a JSON object of an epoch's metrics"),
    ('{"loss": 1}', "'epoch' is None, not an integer >= 1"),
    ('{"epoch": 2, "train_loss": "low", "val_loss": 1, "val_ade": 1, "val_fde": 1}',
     "not a number: 'train_loss' ('low'), 'seconds' (None)"),
])
def test_a_foreign_metrics_line_is_named_by_file_and_line(run, tmp_path, line, why):
    folder = tmp_path / "run"
    folder.mkdir()
    for name in (MARKER, "last.pt"):
        (folder / name).write_bytes((run / name).read_bytes())
    metrics = folder / "metrics.jsonl"
    metrics.write_text((run / "metrics.jsonl").read_text() + line + "\n")
    with pytest.raises(ValueError) as info:
        read_metrics(metrics)
    assert str(info.value) == f"{metrics}: line 2: {why}"
    # --resume reads the file back: one line, no KeyError traceback
    shards = json.loads((run / "eval-test.json").read_text())["shards"]
    text = one_line(runner.invoke(app, train_args(Path(shards), folder, "--epochs", "2", "--resume")))
    assert text == f"error: {metrics}: line 2: {why}"


def test_credentials_in_a_shards_url_are_never_saved_or_shown(shards, tmp_path):
    server = Server(shards.parent)
    port = server.httpd.server_address[1]
    url, shown = f"http://someone:PASS@127.0.0.1:{port}/shards", f"http://***@127.0.0.1:{port}/shards"
    try:
        out = tmp_path / "run"
        result = runner.invoke(app, train_args(url, out, "--cache-dir", str(tmp_path / "cache")))
        assert result.exit_code == 0, result.output
        evaluated = runner.invoke(app, ["evaluate", "--shards", url, "--checkpoint", str(out / "best.pt"), "--device",
                                        "cpu", "--cache-dir", str(tmp_path / "cache"), "--out",
                                        str(tmp_path / "e.json")])
        assert evaluated.exit_code == 0, evaluated.output
    finally:
        server.close()
    assert any(r.startswith("GET /shards/") for r in server.requests)  # it was read through the URL
    assert "PASS" not in result.output + evaluated.output
    for path in [*out.iterdir(), tmp_path / "e.json", *(tmp_path / "cache").rglob("*")]:
        if path.is_file():
            assert b"PASS" not in path.read_bytes(), path
    assert json.loads((out / "eval-test.json").read_text())["shards"] == shown
    assert json.loads((tmp_path / "e.json").read_text())["shards"] == shown
    assert load_checkpoint(out / "best.pt")["data"]["location"] == shown
