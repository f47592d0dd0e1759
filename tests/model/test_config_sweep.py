"""Issue 25 cases 5, 6 and the sweep of every config read from a file someone sent: the TOFG
config (manifest, checkpoint, --config), the model config (checkpoint, --model-config) and the
training settings (checkpoint). Every field with NaN, infinities, -1, 0, huge values and a word
is refused with one error naming the field (and the file, where there is one), or, where the
value is valid, accepted; either way within a fixed time and memory bound. The fields are read
from the dataclasses, so a new field is swept as soon as it exists."""

from __future__ import annotations

import dataclasses
import json
import math
import time
import tracemalloc
from collections.abc import Callable

import pytest
from typer.testing import CliRunner

from tofg_cli.data import app as data_app
from tofg_cli.model import app as model_app
from tests.model.conftest import TINY_CONFIGS
from tests.model.test_checkpoint_safety import honest
from tofg_data.shards.manifest import Manifest, ShardEntry
from tofg_data.tofg.config import TofgConfig, load_config
from tofg_data.tofg.factorised import training_problems
from tofg_model.checkpoint import CheckpointError, bounded_model, check_model, load_checkpoint, save_checkpoint
from tofg_model.models import MODELS, build_model
from tofg_model.models.size import DEPTHS, MAX_DEPTH
from tofg_model.training.train import TrainConfig

# what a stranger might write into a JSON field; 10**20 is the huge int, 1e20 the huge float
BAD = (math.nan, math.inf, -math.inf, 1e20, 10**20, "a", {"x": 1})
EDGE = (-1, 0, -1.0, 0.0)  # valid for some fields (a seed of 0, a dropout of 0), refused by others
SECONDS = 10.0  # what is refused takes milliseconds; the bound is far below the 60 s of issue 25 case 5
PEAK_BYTES = 64 << 20


@pytest.fixture(scope="module", autouse=True)
def warm():
    """Each model built once before anything is measured: the first build imports and initialises
    parts of torch, which is not what the bounds are about."""
    for name in MODELS:
        build_model(name, TINY_CONFIGS[name])
        check_model(name, TINY_CONFIGS[name])  # on the meta device, whose first use imports torch's decompositions


def refusals(kind: str) -> tuple[object, ...]:
    """What a field of type ``kind`` (its annotation) must refuse: all of ``BAD``, less the word
    where the field is a string (whose valid words its own checks decide)."""
    return tuple(v for v in BAD if not (kind == "str" and isinstance(v, str)))


def bounded(run: Callable[[], object]) -> object:
    """``run()``'s result or the exception it raised, checked to take under ``SECONDS`` and
    ``PEAK_BYTES``."""
    tracemalloc.start()
    start = time.perf_counter()
    try:
        outcome = run()
    except Exception as exc:  # the caller checks which
        outcome = exc
    finally:
        seconds = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert seconds < SECONDS and peak < PEAK_BYTES, (seconds, peak)
    return outcome


TOFG_FIELDS = [f.name for f in dataclasses.fields(TofgConfig)]


@pytest.mark.parametrize("field", TOFG_FIELDS)
def test_every_tofg_field_refuses_what_is_not_a_valid_value(field):
    for value in BAD:
        outcome = bounded(lambda: TofgConfig.from_dict({field: value}))
        assert isinstance(outcome, ValueError) and f"TofgConfig.{field}" in str(outcome), (field, value, outcome)
    for value in EDGE:
        outcome = bounded(lambda: TofgConfig.from_dict({field: value}))
        assert isinstance(outcome, (TofgConfig, ValueError)), (field, value, outcome)
        assert isinstance(outcome, TofgConfig) or f"TofgConfig.{field}" in str(outcome), (field, value, outcome)


def test_tofg_ranges_are_declared_and_hold_the_presets():
    """Every number has its range beside it; the presets and the test worlds' radii are in them."""
    for f in dataclasses.fields(TofgConfig):
        assert ("range" in f.metadata) == (f.type in ("int", "float")), f.name
    TofgConfig(map_radius_m=1000.0, agent_radius_m=1000.0, segment_length_m=1.0)
    with pytest.raises(ValueError, match=r"TofgConfig.segment_length_m must be a number in \[0.05, 50\], got 1e-09"):
        TofgConfig(segment_length_m=1e-9)  # the 173 TiB
    with pytest.raises(ValueError, match=r"TofgConfig.future_steps must be an int in \[1, 200\], got '12'"):
        TofgConfig.from_dict({"future_steps": "12"})
    with pytest.raises(ValueError, match=r"TofgConfig.history_frames must be an int .*, got True"):
        TofgConfig(history_frames=True)


def test_every_reader_of_a_tofg_config_refuses_a_bad_one(tmp_path):
    """--config, a manifest (verify and train: training_problems) and a checkpoint."""
    bad = {"segment_length_m": 1e-9}
    (tmp_path / "tofg.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=rf"^{tmp_path / 'tofg.json'}: TofgConfig.segment_length_m"):
        load_config(tmp_path / "tofg.json")
    manifest = Manifest.create(config={"tofg": bad}, code_version="test", sources={},
                               shards=[ShardEntry("train/a.tofg", "train", 1, 1, "0" * 64),
                                       ShardEntry("val/a.tofg", "val", 1, 1, "0" * 64)])
    assert [p.split(":")[0] for p in training_problems(manifest)] == ["config.tofg"]
    checkpoint = honest()
    checkpoint["data"]["tofg"] = bad
    save_checkpoint(tmp_path / "c.pt", checkpoint)
    with pytest.raises(CheckpointError, match=rf"^{tmp_path / 'c.pt'}: data.tofg: TofgConfig.segment_length_m"):
        load_checkpoint(tmp_path / "c.pt")


MODEL_FIELDS = [(name, f.name, f.type) for name in MODELS
                for f in dataclasses.fields(type(build_model(name, TINY_CONFIGS[name]).config))]


@pytest.mark.parametrize("name, field, kind", MODEL_FIELDS, ids=[f"{n}.{f}" for n, f, _ in MODEL_FIELDS])
def test_every_model_field_refuses_what_is_not_a_valid_value(name, field, kind):
    """NaN, infinities, huge values and wrong types are refused naming the field; -1 and 0 are
    refused or build a model, in bounded time and memory."""
    for value in refusals(kind):
        outcome = bounded(lambda: bounded_model(name, {**TINY_CONFIGS[name], field: value}))
        assert isinstance(outcome, ValueError) and field in str(outcome), (name, field, value, outcome)
    for value in EDGE:
        outcome = bounded(lambda: bounded_model(name, {**TINY_CONFIGS[name], field: value}))
        assert not isinstance(outcome, Exception) or (isinstance(outcome, ValueError) and field in str(outcome)), \
            (name, field, value, outcome)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_a_deep_model_is_refused_before_anything_is_built(name):
    """Case 5: 100,000 layers of width 1 took 60 s to a MemoryError; now every depth setting of
    every model is bounded first, at once."""
    assert DEPTHS[name]
    for field in DEPTHS[name]:
        outcome = bounded(lambda: bounded_model(name, {**TINY_CONFIGS[name], field: 100_000}))
        assert isinstance(outcome, ValueError), (name, field, outcome)
        assert str(outcome) == f"{field} is 100000; a model may have at most {MAX_DEPTH} (model {name!r})"


@pytest.mark.parametrize("name, field, kind", [f for f in MODEL_FIELDS if f[2] in ("int", "int | None")],
                         ids=[f"{n}.{f}" for n, f, k in MODEL_FIELDS if k in ("int", "int | None")])
def test_every_int_setting_at_100000_is_checked_quickly(name, field, kind):
    """A width that large is refused by the parameter count on the meta device, a depth by
    size.DEPTHS before it; a new depth setting missing from DEPTHS makes this test slow, and fail."""
    outcome = bounded(lambda: check_model(name, {**TINY_CONFIGS[name], field: 100_000}))
    assert outcome is None or (isinstance(outcome, ValueError) and str(outcome)), (name, field, outcome)


def test_a_checkpoint_asking_for_a_deep_or_infinite_model_is_refused_naming_it(tmp_path):
    """Case 5 and 10 through the file: simulate, attention and evaluate all load with
    load_checkpoint; the CLI says it in one line."""
    for change, message in (({"graph_layers": 100_000, "hidden": 1}, "graph_layers is 100000"),
                            ({"position_scale_m": math.inf}, "TofgGatConfig.position_scale_m must be a finite")):
        checkpoint = honest()
        checkpoint["model"]["config"].update(change)
        save_checkpoint(tmp_path / "c.pt", checkpoint)
        outcome = bounded(lambda: load_checkpoint(tmp_path / "c.pt"))
        assert isinstance(outcome, CheckpointError) and str(outcome).startswith(f"{tmp_path / 'c.pt'}: model "), outcome
        assert message in str(outcome)
        result = CliRunner().invoke(model_app, ["evaluate", "--shards", str(tmp_path), "--checkpoint",
                                                str(tmp_path / "c.pt")])
        lines = result.stderr.splitlines()
        assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith(f"error: {tmp_path / 'c.pt'}: ")
        assert message in lines[0]


TRAIN_FIELDS = [(f.name, f.type) for f in dataclasses.fields(TrainConfig)]


@pytest.mark.parametrize("field, kind", TRAIN_FIELDS, ids=[f for f, _ in TRAIN_FIELDS])
def test_every_training_setting_refuses_what_is_not_a_valid_value(field, kind):
    """A resumed run's settings come from its checkpoint."""
    for value in refusals(kind):
        outcome = bounded(lambda: TrainConfig.from_dict({field: value}))
        assert isinstance(outcome, ValueError) and field in str(outcome), (field, value, outcome)
    for value in EDGE:
        outcome = bounded(lambda: TrainConfig.from_dict({field: value}))
        assert isinstance(outcome, TrainConfig) or field in str(outcome), (field, value, outcome)


@pytest.mark.parametrize("key, value", [("batch_size", 0), ("heading_weight", math.nan),
                                        ("heading_weight", math.inf), ("batch_size", 10**20)])
def test_the_training_settings_evaluate_reads_from_a_checkpoint_are_checked(tmp_path, key, value):
    checkpoint = honest()
    checkpoint["train_config"][key] = value
    save_checkpoint(tmp_path / "c.pt", checkpoint)
    with pytest.raises(CheckpointError, match=rf"^{tmp_path / 'c.pt'}: train_config.{key} is "):
        load_checkpoint(tmp_path / "c.pt")


CLI_BAD = ("NaN", "Infinity", "-Infinity", "1e20", "100000000000000000000", '"a"', '{"x": 1}')


@pytest.mark.parametrize("field", TOFG_FIELDS)
def test_every_tofg_field_from_a_config_file_is_one_line_naming_the_file(field, tmp_path):
    """``--config`` of build and render: the file and the field, exit 2, before any scene is read."""
    config = tmp_path / "tofg.json"
    for value in CLI_BAD:
        config.write_text(f'{{"{field}": {value}}}')
        for args in (["build", str(tmp_path / "scenes"), str(tmp_path / "t.parquet"), "--out", str(tmp_path / "o")],
                     ["render", "--scenes", str(tmp_path), "--scenarios", str(tmp_path / "t.parquet")]):
            result = bounded(lambda: CliRunner().invoke(data_app, [*args, "--config", str(config)]))
            lines = result.stderr.splitlines()
            assert result.exit_code == 2 and len(lines) == 1, (field, value, result.output)
            assert lines[0].startswith(f"error: {config}: TofgConfig.{field} "), (field, value, lines)


def model_flag_refuses(name: str, field: str, value: str, compare: bool, tmp_path) -> None:
    """``train --model-config`` (or ``compare --model-configs``) with ``field`` set to the JSON text
    ``value`` ends in one line naming the flag and the field, exit 2, before the shards are opened."""
    settings = f'{{"{field}": {value}}}'
    args, flag = ((["compare", "--models", name, "--model-configs", f'{{"{name}": {settings}}}'],
                   f"--model-configs {name}") if compare else
                  (["train", "--model", name, "--model-config", settings], "--model-config"))
    result = bounded(lambda: CliRunner().invoke(model_app, [*args, "--shards", str(tmp_path / "nowhere"), "--out",
                                                            str(tmp_path / "o")]))
    lines = result.stderr.splitlines()
    assert result.exit_code == 2 and len(lines) == 1, (name, field, value, result.output)
    assert lines[0].startswith(f"error: {flag}: ") and field in lines[0], (name, field, value, lines)


@pytest.mark.parametrize("name, field, kind", MODEL_FIELDS, ids=[f"{n}.{f}" for n, f, _ in MODEL_FIELDS])
def test_every_model_field_from_the_command_line_is_one_line_naming_the_flag(name, field, kind, tmp_path):
    """Every field through the flag (the values: the library sweep above, and the next test)."""
    model_flag_refuses(name, field, "NaN", False, tmp_path)


@pytest.mark.parametrize("value", CLI_BAD)
@pytest.mark.parametrize("compare", [False, True])
def test_every_bad_value_of_a_model_field_from_the_command_line_names_the_flag(value, compare, tmp_path):
    model_flag_refuses("tofg-gat", "position_scale_m", value, compare, tmp_path)
