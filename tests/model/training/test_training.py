"""Training and evaluation end to end on a tiny TOFG-GAT: the run folder, checkpoints that load with
``weights_only=True``, an interrupted run resumed to the very weights of an uninterrupted one,
shards of another TOFG config refused, and a 2-process torchrun (gloo) run interrupted mid-epoch on
one rank, resumed, and evaluated."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from tofg_cli.model import app
from tests.model.data.test_dataset import FAST, world_sample, write_shard_set
from tofg_data.output_folders import MARKER
from tofg_data.shards import ShardSet
from tofg_data.tofg.config import preset
from tofg_data.tofg.factorised import materialise
from tofg_model.training import objective as objective_module
from tofg_model.checkpoint import (CheckpointError, IncompatibleShards, load_checkpoint, model_from_checkpoint,
                                   read_checkpoint)
from tofg_model.data import ShardBatches, collate
from tofg_model.evaluate import evaluate_checkpoint
from tofg_model.metrics import trajectory_errors
from tofg_model.models import build_model
from tofg_model.models.tofg_gat import LITERAL_TOFG_GAT
from tofg_model.training.schedule import learning_rate
from tofg_model.training.train import StopRequests, TrainConfig, TrainingInterrupted, train

REPO = Path(__file__).resolve().parents[3]
TINY = {"hidden": 8, "embed_layers": 2, "embed_hidden": 8, "graph_layers": 1, "decoder_layers": 2,
        "decoder_hidden": 8}
LAYOUT = {"train": [4, 3, 4, 5], "val": [3, 2], "test": [3]}  # 16 / 5 / 3 samples
METRIC_KEYS = {"epoch", "train_loss", "val_loss", "val_ade", "val_fde", "val_ahe", "val_fhe", "train_samples",
               "val_samples", "seconds", "samples_per_s"}


def config(**changes) -> TrainConfig:
    return TrainConfig(**{"model_config": TINY, "epochs": 2, "lr": 1e-3, "workers": 0, **changes})


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # deterministic sums, and the machine is shared
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def shard_root(tmp_path_factory) -> Path:
    """Egos at 8 speeds on a straight lane: targets a model can learn from the flow features."""
    speeds = [1.0 + 0.5 * k for k in range(8)]
    root = tmp_path_factory.mktemp("runs") / "shards"
    write_shard_set(root, LAYOUT, lambda i: world_sample(speeds[(i * 3) % 8]))
    return root


def metrics_lines(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_cli_train_writes_the_run_and_evaluate_prints_the_table(shard_root, tmp_path):
    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", "--shards", str(shard_root), "--out", str(run), "--epochs", "2",
                                      "--lr", "1e-3", "--workers", "0", "--model-config", json.dumps(TINY),
                                      "--cache-dir", str(tmp_path / "cache"), "--device", "cpu"])
    assert result.exit_code == 0, result.output
    assert {p.name for p in run.iterdir()} == {"last.pt", "best.pt", "metrics.jsonl", "loss.png", "eval-test.json",
                                              MARKER}
    lines = metrics_lines(run)
    assert [r["epoch"] for r in lines] == [1, 2] and all(set(r) == METRIC_KEYS for r in lines)
    assert all(r["train_samples"] == 16 and r["val_samples"] == 5 for r in lines)
    assert (run / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    best, last = load_checkpoint(run / "best.pt"), load_checkpoint(run / "last.pt")
    best_epoch = min(lines, key=lambda r: r["val_loss"])["epoch"]
    assert best["progress"]["epoch"] == best_epoch and best["best"]["val_loss"] == pytest.approx(
        min(r["val_loss"] for r in lines), rel=1e-12)
    assert last["progress"] == {"epoch": 2, "batches_done": 0, "world_size": 1, "train_loss_sum": 0.0,
                                "train_samples": 0, "seconds": 0.0, "stale_epochs": int(best_epoch == 1)}
    assert last["train_config"] == config(batch_size=3).to_dict()
    manifest = ShardSet.open(shard_root, cache_dir=tmp_path / "cache").manifest
    assert last["data"] == {"location": str(shard_root), "config_hash": manifest.config_hash,
                            "tofg": FAST.to_dict()}

    # the test table at the end of training is best.pt's, and equals a direct computation
    saved = json.loads((run / "eval-test.json").read_text())
    model = model_from_checkpoint(read_checkpoint(run / "best.pt")).eval()
    with ShardSet.open(shard_root, cache_dir=tmp_path / "cache") as shards:
        batch = collate([materialise(s) for s in shards.samples("test")])
    with torch.no_grad():
        errors = trajectory_errors(model(batch), batch.target)
    for name in ("ade", "fde", "ahe", "fhe"):
        assert saved[name] == pytest.approx(errors[name].double().mean().item(), rel=1e-5)
    assert saved["samples"] == 3 and saved["split"] == "test" and saved["epoch"] == best_epoch

    shown = CliRunner().invoke(app, ["evaluate", "--shards", str(shard_root), "--checkpoint", str(run / "best.pt"),
                                     "--split", "val", "--cache-dir", str(tmp_path / "cache"), "--device", "cpu",
                                     "--out", str(run / "eval-val.json")])
    assert shown.exit_code == 0, shown.output
    assert f"written: {run / 'eval-val.json'}" in " ".join(shown.output.split())
    val = json.loads((run / "eval-val.json").read_text())
    assert val["samples"] == 5 and val["loss"] == pytest.approx(best["best"]["val_loss"], rel=1e-5)
    for name in ("ADE", "FDE", "AHE", "FHE"):
        assert f"{name}" in shown.output and f"{val[name.lower()]:.4f}" in shown.output


def test_checkpoints_hold_only_tensors_and_plain_values(shard_root, tmp_path):
    train(shard_root, tmp_path / "run", config(epochs=1), cache_dir=tmp_path / "cache")
    raw = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    assert set(raw) == {"format", "model", "optimizer", "train_config", "data", "progress", "best"}
    assert raw["model"]["name"] == "tofg-gat" and raw["model"]["config"]["hidden"] == 8
    foreign = tmp_path / "foreign.pt"
    torch.save({**raw, "train_config": config()}, foreign)  # a dataclass needs unpickling: refused
    with pytest.raises(CheckpointError, match="not a loadable checkpoint"):
        load_checkpoint(foreign)
    torch.save({"state": raw["model"]["state"]}, foreign)
    with pytest.raises(CheckpointError, match="not a tofg-model-checkpoint/1 checkpoint"):
        load_checkpoint(foreign)


def test_cli_evaluates_a_reference_predictor_and_refuses_bad_budgets(shard_root, tmp_path):
    runner = CliRunner()
    shown = runner.invoke(app, ["evaluate", "--shards", str(shard_root), "--model", "constant-velocity", "--split",
                                "val", "--cache-dir", str(tmp_path / "cache")])
    assert shown.exit_code == 0, shown.output
    with ShardSet.open(shard_root) as shard_set:
        batch = collate([materialise(s) for s in shard_set.samples("val")])
    ade = trajectory_errors(build_model("constant-velocity")(batch), batch.target)["ade"].mean().item()
    assert f"{ade:.4f}" in shown.output
    neither = runner.invoke(app, ["evaluate", "--shards", str(shard_root)])
    assert neither.exit_code == 2 and "either --checkpoint or --model" in neither.output
    bad = runner.invoke(app, ["train", "--shards", str(shard_root), "--out", str(tmp_path / "r"), "--budget", "gpu"])
    assert bad.exit_code == 2 and "unknown budget 'gpu'; choose one of paper, cpu, converge, smoke" in bad.output


def test_a_checkpoint_from_before_the_output_setting_loads_in_the_absolute_form(shard_root, tmp_path):
    train(shard_root, tmp_path / "run", config(epochs=1), cache_dir=tmp_path / "cache")
    checkpoint = read_checkpoint(tmp_path / "run" / "best.pt")
    assert checkpoint.model_config["output"] == "cv-residual"
    assert model_from_checkpoint(checkpoint).config.output == "cv-residual"
    del checkpoint.model_config["output"]  # as written before models had the setting
    assert model_from_checkpoint(checkpoint).config.output == "absolute"
    # before TOFG-GAT had conditioning settings, it was the literal form, whatever the defaults are now
    train(shard_root, tmp_path / "literal", config(epochs=1, model_config={**TINY, **LITERAL_TOFG_GAT}),
          cache_dir=tmp_path / "cache")
    checkpoint = read_checkpoint(tmp_path / "literal" / "best.pt")
    for key in LITERAL_TOFG_GAT:
        del checkpoint.model_config[key]
    rebuilt = model_from_checkpoint(checkpoint).config
    assert {key: getattr(rebuilt, key) for key in LITERAL_TOFG_GAT} == LITERAL_TOFG_GAT


def test_patience_stops_a_run_once_validation_has_not_improved_for_that_many_epochs(shard_root, tmp_path):
    """At a rate too high to keep improving, the run ends at the first epoch `patience` epochs past
    its best, computed here from the validation losses it recorded; without patience it runs all."""
    result = train(shard_root, tmp_path / "run", config(epochs=8, lr=0.3, patience=1), cache_dir=tmp_path / "cache")
    losses = [json.loads(line)["val_loss"] for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    best, expected = 0, None
    for epoch, loss in enumerate(losses, start=1):
        if loss < (losses[best - 1] if best else float("inf")):
            best = epoch
        if epoch - best >= 1:
            expected = epoch
            break
    assert expected is not None and len(losses) == expected < 8, losses
    assert result.epochs == expected and result.best_epoch == best


def test_the_plateau_schedule_halves_the_rate_at_each_epoch_without_a_better_validation_loss(shard_root, tmp_path):
    """converge's schedule: each epoch runs at lr x 0.5^(earlier epochs that did not improve the best
    validation loss); the count is in the checkpoint, so a resumed run continues at its rate."""
    assert learning_rate(1e-3, "plateau", 0, 500, 1000, stale_epochs=3) == 1e-3 / 8
    assert learning_rate(1e-3, "plateau", 10, 4, 1000, stale_epochs=1) == pytest.approx(1e-3 * 0.5 * 5 / 10)
    run = tmp_path / "run"
    train(shard_root, run, config(epochs=4, lr=0.3, schedule="plateau"), cache_dir=tmp_path / "cache")
    losses = [r["val_loss"] for r in metrics_lines(run)]
    stale = [loss >= min(losses[:e], default=float("inf")) for e, loss in enumerate(losses)]
    assert sum(stale[:-1]) >= 1, losses  # at this rate some epoch does not improve: the check can fail
    last = load_checkpoint(run / "last.pt")
    assert last["progress"]["stale_epochs"] == sum(stale)
    assert last["optimizer"]["param_groups"][0]["lr"] == pytest.approx(0.3 * 0.5 ** sum(stale[:-1]))
    resumed = train(shard_root, run, config(epochs=5, lr=0.3, schedule="plateau"), resume=True,
                    cache_dir=tmp_path / "cache")
    assert resumed.epochs == 5
    assert load_checkpoint(run / "last.pt")["optimizer"]["param_groups"][0]["lr"] == pytest.approx(
        0.3 * 0.5 ** sum(stale))


def test_interrupted_run_resumes_to_the_weights_of_an_uninterrupted_one(shard_root, tmp_path, monkeypatch):
    whole = train(shard_root, tmp_path / "whole", config(epochs=3), cache_dir=tmp_path / "cache")
    steps_per_epoch = 6  # 16 samples in batches of 3, one reader
    calls = []
    real_loss = objective_module.imitation_loss

    def interrupting_loss(*args, **kwargs):
        calls.append(1)
        if len(calls) == steps_per_epoch + 2:  # in the second epoch, after two of its steps
            os.kill(os.getpid(), signal.SIGINT)
        return real_loss(*args, **kwargs)

    monkeypatch.setattr(objective_module, "imitation_loss", interrupting_loss)
    run = tmp_path / "run"
    handler = signal.getsignal(signal.SIGINT)
    with pytest.raises(TrainingInterrupted, match="interrupted in epoch 2 after 2 batches"):
        train(shard_root, run, config(epochs=3), cache_dir=tmp_path / "cache")
    stopped = load_checkpoint(run / "last.pt")
    assert stopped["progress"]["epoch"] == 1 and stopped["progress"]["batches_done"] == 2
    assert len(metrics_lines(run)) == 1 and signal.getsignal(signal.SIGINT) is handler

    with pytest.raises(FileExistsError, match="already holds a run"):
        train(shard_root, run, config(epochs=3), cache_dir=tmp_path / "cache")
    with pytest.raises(ValueError, match="only epochs, patience may change: lr: run 0.001, now 0.01"):
        train(shard_root, run, config(epochs=3, lr=1e-2), resume=True, cache_dir=tmp_path / "cache")
    resumed = train(shard_root, run, config(epochs=3), resume=True, cache_dir=tmp_path / "cache")
    assert len(calls) == 3 * steps_per_epoch  # every step once: none repeated, none left out

    finished = {name: load_checkpoint(path / "last.pt") for name, path in (("whole", whole.out), ("run", run))}
    assert same_weights(finished["whole"]["model"]["state"], finished["run"]["model"]["state"])
    assert finished["whole"]["optimizer"]["state"][0]["step"] == finished["run"]["optimizer"]["state"][0]["step"]
    drop = ("seconds", "samples_per_s")
    assert ([{k: v for k, v in r.items() if k not in drop} for r in metrics_lines(run)]
            == [{k: v for k, v in r.items() if k not in drop} for r in metrics_lines(whole.out)])
    assert resumed.test == whole.test and resumed.best_epoch == whole.best_epoch


def test_stop_requests_wait_for_the_step_but_a_second_ctrl_c_does_not():
    before = signal.getsignal(signal.SIGTERM)
    with StopRequests() as stops:
        assert stops.signum == signal.SIGINT and not stops.requested
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGTERM)  # torchrun's, after a Ctrl-C: still a request
        assert stops.requested and stops.signum == signal.SIGTERM  # the run will exit 143
        os.kill(os.getpid(), signal.SIGINT)
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGTERM) is before


def test_shards_of_another_tofg_config_are_refused(shard_root, tmp_path):
    train(shard_root, tmp_path / "run", config(epochs=1), cache_dir=tmp_path / "cache")
    evaluated = (tmp_path / "run" / "eval-test.json").read_text()
    paper = tmp_path / "paper_shards"
    write_shard_set(paper, {"test": [2]}, lambda i: world_sample(2.0), tofg=preset("paper").to_dict())
    expected = ("was built with another TOFG config than the model was trained on .*: agent_radius_m: trained "
                "40.0, shards 50.0; map_radius_m: trained 40.0, shards 50.0; segment_length_m: trained 1.0, "
                "shards 0.3$")
    with pytest.raises(IncompatibleShards, match=expected):
        evaluate_checkpoint(tmp_path / "run" / "best.pt", paper, "test", cache_dir=tmp_path / "cache")
    result = CliRunner().invoke(app, ["evaluate", "--shards", str(paper), "--checkpoint",
                                      str(tmp_path / "run" / "best.pt"), "--cache-dir", str(tmp_path / "cache")])
    assert result.exit_code == 2 and "segment_length_m: trained 1.0, shards 0.3" in " ".join(result.output.split())
    assert (tmp_path / "run" / "eval-test.json").read_text() == evaluated
    with pytest.raises(IncompatibleShards, match="segment_length_m"):
        train(paper, tmp_path / "run", resume=True, cache_dir=tmp_path / "cache")


INTERRUPT_RANK_1 = """
import os, signal, sys
from tofg_model.training import objective
real = objective.imitation_loss
calls = []
def loss(*args, **kwargs):
    calls.append(1)
    if os.environ["RANK"] == "1" and len(calls) == {step}:
        os.kill(os.getpid(), signal.SIGTERM)
    return real(*args, **kwargs)
objective.imitation_loss = loss
from tofg_cli.model import app
app(["train", *sys.argv[1:]], prog_name="ranks")
"""


def torchrun(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                           *args], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=240)


def test_torchrun_two_processes_interrupted_resumed_and_evaluated(shard_root, tmp_path):
    run, cache = tmp_path / "ddp", tmp_path / "cache"
    options = ["--shards", str(shard_root), "--out", str(run), "--epochs", "2", "--lr", "1e-3", "--workers", "1",
               "--model-config", json.dumps(TINY), "--device", "cpu", "--cache-dir", str(cache)]
    shards = ShardSet.open(shard_root, cache_dir=cache)
    ranks = [ShardBatches(shards, "train", batch_size=3, shuffle=True, rank=r, world_size=2, num_workers=1,
                          equalise=True) for r in range(2)]
    steps = []
    for epoch in range(2):
        for d in ranks:
            d.set_epoch(epoch)
        steps.append(ranks[0].steps())
        assert steps[-1] == min(sum(d.worker_batches()) for d in ranks) == ranks[1].steps()

    stopped = torchrun("--no-python", sys.executable, "-c", INTERRUPT_RANK_1.format(step=steps[0] + 1), *options)
    assert stopped.returncode != 0
    assert "interrupted in epoch 2 after 1 batches" in stopped.stdout, stopped.stdout + stopped.stderr
    progress = load_checkpoint(run / "last.pt")["progress"]
    assert (progress["epoch"], progress["batches_done"], progress["world_size"]) == (1, 1, 2)

    # as users run it: the tofg-model command on every rank
    resumed = torchrun("--no-python", str(Path(sys.executable).with_name("tofg-model")), "train", *options, "--resume")
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    lines = metrics_lines(run)
    assert [r["epoch"] for r in lines] == [1, 2]
    for line, epoch_steps in zip(lines, steps):  # every rank ran the same steps: whole batches of 3 or less
        assert epoch_steps * 2 <= line["train_samples"] <= epoch_steps * 2 * 3
        assert line["val_samples"] == 5
    assert resumed.stdout.count("2 epochs in") == 1  # rank 0 alone prints
    in_run = json.loads((run / "eval-test.json").read_text())
    alone = evaluate_checkpoint(run / "best.pt", shard_root, "test", device="cpu", cache_dir=cache)
    assert in_run["samples"] == alone.samples == 3
    for name in ("ade", "fde", "ahe", "fhe", "loss"):
        assert in_run[name] == pytest.approx(getattr(alone, name), rel=1e-5)
