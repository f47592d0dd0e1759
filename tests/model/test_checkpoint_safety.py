"""A checkpoint from a stranger is untrusted input (issue 16 case 5): whatever the file holds,
loading it gives one CheckpointError naming the file, never torch's advice to drop weights_only,
and nothing is allocated for a model its weights do not fit."""

from __future__ import annotations

import pickle
import tracemalloc
import zipfile

import pytest
import torch
from typer.testing import CliRunner

from tofg_cli.model import app
from tests.model.conftest import TINY_CONFIGS
from tofg_model.checkpoint import (MAX_PARAMETERS, CheckpointError, bounded_model, load_checkpoint,
                                   model_from_checkpoint, read_checkpoint, save_checkpoint)
from tofg_model.models import build_model

TINY = TINY_CONFIGS["tofg-gat"]


def honest() -> dict:
    """A checkpoint as training writes it, of a tiny TOFG-GAT after one optimizer step."""
    model = build_model("tofg-gat", TINY)
    optimizer = torch.optim.Adam(model.parameters())
    sum(p.sum() for p in model.parameters()).backward()
    optimizer.step()
    return {"model": {"name": "tofg-gat", "config": model.config.to_dict(), "state": model.state_dict()},
            "optimizer": optimizer.state_dict(), "train_config": {"batch_size": 3, "heading_weight": 1.0},
            "data": {"location": "shards", "config_hash": "0" * 64, "tofg": {}},
            "progress": {"epoch": 1, "batches_done": 0, "world_size": 1, "train_loss_sum": 0.0, "train_samples": 0,
                         "seconds": 0.0},
            "best": {"val_loss": float("inf"), "epoch": 0}}


def refused(path, match: str) -> CheckpointError:
    with pytest.raises(CheckpointError, match=match) as info:
        load_checkpoint(path)
    assert str(info.value).startswith(f"{path}: ") and "weights_only" not in str(info.value)
    return info.value


def test_an_honest_checkpoint_loads(tmp_path):
    save_checkpoint(tmp_path / "ok.pt", honest())
    model = model_from_checkpoint(read_checkpoint(tmp_path / "ok.pt"))
    assert model.config.hidden == TINY["hidden"]


@pytest.mark.parametrize("content", [b"hello\n", b"", b"PK\x03\x04" + bytes(40), pickle.dumps({"a": 1})])
def test_a_file_that_is_not_a_checkpoint(tmp_path, content):
    path = tmp_path / "bad.pt"
    path.write_bytes(content)
    refused(path, r"not a loadable checkpoint: not the zip archive torch\.save writes")


def test_an_archive_of_code_or_of_a_compressed_bomb_is_refused(tmp_path):
    path = tmp_path / "code.pt"
    torch.save({"format": "tofg-model-checkpoint/1", "hook": print}, path)  # a function: would need unpickling
    refused(path, r"not a loadable checkpoint: torch\.load refuses it \(UnpicklingError; a tofg-model-checkpoint/1 "
                  r"checkpoint holds tensors and plain values only")
    bomb = tmp_path / "bomb.pt"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as archive:  # 64 MB of zeros in about 60 KB
        archive.writestr("c/data/0", bytes(64 << 20))
    refused(bomb, r"entry 'c/data/0' is compressed or claims 67108864 bytes of a \d+-byte file")


def test_saved_values_of_the_wrong_kind(tmp_path):
    path = tmp_path / "c.pt"
    torch.save(["a", "list"], path)
    refused(path, r"not a tofg-model-checkpoint/1 checkpoint \(format 'list'\)")
    cases = [(lambda c: c.pop("data"), r"no 'data' in the checkpoint"),
             (lambda c: c["progress"].update(epoch=-1), r"'progress\.epoch' is -1, not an int >= 0"),
             (lambda c: c["progress"].update(stale_epochs=-2), r"'progress\.stale_epochs' is -2, not an int >= 0"),
             (lambda c: c["progress"].update(stale_epochs=True), r"'progress\.stale_epochs' is True"),
             (lambda c: c["model"].update(config=[1, 2]), r"'model\.config' is \[1, 2\], not dict"),
             (lambda c: c["train_config"].update(batch_size="3"), r"'train_config\.batch_size' is '3'"),
             (lambda c: c["model"]["state"].update(extra=3), r"model\.state\['extra'\] is not a named tensor")]
    for change, match in cases:
        checkpoint = honest()
        change(checkpoint)
        save_checkpoint(path, checkpoint)
        refused(path, match)


def test_weights_that_do_not_fit_the_config_are_refused_before_building(tmp_path):
    path = tmp_path / "c.pt"
    checkpoint = honest()
    name = next(iter(checkpoint["model"]["state"]))
    checkpoint["model"]["state"][name] = torch.zeros(3, 3)
    save_checkpoint(path, checkpoint)
    refused(path, rf"the weights do not fit model 'tofg-gat' with its config: {name}: model \([\d, ]+\), "
                  r"checkpoint \(3, 3\)")
    checkpoint = honest()
    checkpoint["model"]["config"]["hidden"] = 1 << 20  # 2^40 weights: refused from the shapes alone
    save_checkpoint(path, checkpoint)
    tracemalloc.start()
    refused(path, r"model 'tofg-gat': .* parameters; at most 134,217,728")
    assert tracemalloc.get_traced_memory()[1] < 50 << 20
    tracemalloc.stop()
    checkpoint = honest()
    first = next(iter(checkpoint["optimizer"]["state"].values()))
    first["exp_avg"] = torch.zeros(7)
    save_checkpoint(path, checkpoint)
    refused(path, r"the optimizer's exp_avg of parameter 0 is \(7,\)")
    first["exp_avg"], first["step"] = torch.zeros(first["exp_avg_sq"].shape), "many"
    save_checkpoint(path, checkpoint)
    refused(path, r"the optimizer state of parameter 0 is not Adam's \['exp_avg', 'exp_avg_sq', 'step'\] tensors")


def test_model_settings_are_bounded_and_must_be_an_object():
    with pytest.raises(ValueError, match=r"would have [\d,]+ parameters; at most"):
        bounded_model("tofg-gat", {"hidden": 1 << 20, "heads": 1})
    with pytest.raises(ValueError, match=r"the model config is a list"):
        bounded_model("tofg-gat", [1, 2])
    assert sum(p.numel() for p in bounded_model("tofg-gat", TINY).parameters()) < MAX_PARAMETERS


def test_cli_reports_checkpoints_and_model_settings_in_one_line(tmp_path):
    (tmp_path / "six.pt").write_text("hello\n")
    runner = CliRunner()
    result = runner.invoke(app, ["evaluate", "--shards", str(tmp_path), "--checkpoint", str(tmp_path / "six.pt")])
    assert result.exit_code == 2 and "six.pt: not a loadable checkpoint: not the zip archive" in result.output
    assert "weights_only" not in result.output and "Traceback" not in result.output
    for config, message in (("[1,2]", "is not a JSON object of settings"), ("{oops", "--model-config: not JSON")):
        result = runner.invoke(app, ["train", "--shards", str(tmp_path), "--out", str(tmp_path / "run"),
                                     "--model-config", config])
        assert result.exit_code == 2 and message in result.output, result.output
