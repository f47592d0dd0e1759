"""Checkpoints of a training run: plain tensors and JSON-able values only, so that
``torch.load(path, weights_only=True)`` reads them and nothing is ever unpickled; written
atomically; tied to the TOFG configuration of the shards the model was trained on.

Layout (``FORMAT``)::

    format           "tofg-model-checkpoint/1"
    model            {"name", "config": the model's config.to_dict(), "state": state dict}
    optimizer        the optimizer's state dict
    train_config     TrainConfig.to_dict()
    data             {"location", "config_hash": the manifest's, "tofg": the manifest's config["tofg"]}
    progress         {"epoch": epochs finished, "batches_done": of the next one, "world_size",
                      "train_loss_sum", "train_samples", "seconds": of that partial epoch,
                      "stale_epochs": finished epochs that did not improve the best validation
                      loss (the plateau schedule's halvings; absent in older checkpoints: 0)}
    best             {"val_loss", "epoch"} of the best epoch so far (val_loss inf before the first)

No RNG state is stored: every training step seeds torch from (seed, epoch, step, rank), so a
resumed run draws what the uninterrupted one would have.

A checkpoint from someone else is untrusted input. ``load_checkpoint`` checks that the file is
torch.save's archive of stored (uncompressed) entries, every field of the layout above that is
read (types and ranges), and every weight's name and shape and the optimizer's state against
the model its config builds, built first on torch's "meta" device, which allocates nothing (at
most ``MAX_PARAMETERS``), after its depths are bounded (``models/size.py``), so that even the meta
build is quick. Every failure is a ``CheckpointError`` naming the file. ``read_checkpoint`` gives
the checked checkpoint as a frozen ``Checkpoint``, which its readers use instead of the keys.
"""

from __future__ import annotations

import warnings
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from tofg_data.atomic_files import atomic_output
from tofg_data.shards.manifest import Manifest
from tofg_data.tofg.config import TofgConfig
from tofg_model.setting_ranges import out_of_range
from tofg_model.models import build_model, edge_kernel
from tofg_model.models.size import check_depths
from tofg_model.models.tofg_gat import LITERAL_TOFG_GAT

FORMAT = "tofg-model-checkpoint/1"
# the most parameters a model may have, whether from a checkpoint or --model-config: 2^27 (512 MiB
# of float32 weights, 1.5 GiB with Adam's state) is over 200 times the paper's TOFG-GAT
MAX_PARAMETERS = 1 << 27
# what torch.optim.Adam (amsgrad off, as training makes it) keeps per parameter
_ADAM_STATE = {"step", "exp_avg", "exp_avg_sq"}
# the fields of a checkpoint that are read, and their types; a nested dict is a nested layout
# (float fields accept ints: JSON and torch keep 0 for 0.0)
_LAYOUT: dict[str, Any] = {
    "format": str,
    "model": {"name": str, "config": dict, "state": dict},
    "optimizer": {"state": dict, "param_groups": list},
    "train_config": {"batch_size": int, "heading_weight": float},  # what evaluate reads; train checks all
    "data": {"location": str, "config_hash": str, "tofg": dict},
    "progress": {"epoch": int, "batches_done": int, "world_size": int, "train_loss_sum": float, "train_samples": int,
                 "seconds": float},
    "best": {"val_loss": float, "epoch": int},
}
# fields checked the same way where present: added after checkpoints that lack them were written
_OPTIONAL_LAYOUT: dict[str, Any] = {"progress": {"stale_epochs": int}}


class CheckpointError(ValueError):
    """A file that is not a checkpoint of this format."""


class IncompatibleShards(ValueError):
    """Shards built with another TOFG configuration than the checkpoint's model was trained on."""


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint read and checked by ``load_checkpoint``, field by field instead of by string
    keys (the file keeps the layout of ``FORMAT``, above)."""

    model_name: str  # a registered model
    model_config: dict[str, Any]  # as saved: ``saved_config`` reads it as it was meant when saved
    state: dict[str, torch.Tensor]  # the model's weights, checked to fit its config
    optimizer: dict[str, Any]  # Adam's state dict, checked to fit the model's parameters
    train_config: dict[str, Any]  # TrainConfig.to_dict() of the run
    data_location: str  # the shard set trained on, only ever shown
    config_hash: str  # its manifest's config hash
    tofg: dict[str, Any]  # its manifest's TOFG config, as recorded (compared field by field with a set's)
    progress: dict[str, Any]  # epoch, batches_done, world_size, train_loss_sum, train_samples, seconds
    best: dict[str, Any]  # val_loss and epoch of the best epoch so far

    @property
    def tofg_config(self) -> TofgConfig:
        """The TOFG config the model was trained on (checked valid on load)."""
        return TofgConfig.from_dict(self.tofg)

    @property
    def saved_config(self) -> dict[str, Any]:
        """The model config the weights were trained with: the saved one over the defaults of when it
        was saved (``_saved_config``)."""
        return _saved_config(self.model_name, self.model_config)


def checkpoint_labels(runs: Sequence[tuple[str, str]]) -> list[str]:
    """How tables name checkpoints, given (path, model name) pairs: ``<model> (<run folder>)``, or
    ``<model> (<path>)`` where two would read the same (a table must never merge two runs)."""
    short = [f"{model} ({Path(path).parent.name})" for path, model in runs]
    return [f"{model} ({path})" if short.count(label) > 1 else label for label, (path, model) in zip(short, runs)]


def save_checkpoint(path: Path, checkpoint: dict[str, Any]) -> None:
    """Write ``checkpoint`` to ``path`` atomically (a crash or a full disk leaves the previous file);
    a failed write is an ``OSError`` naming ``path``."""
    with atomic_output(Path(path)) as tmp:
        try:
            torch.save({"format": FORMAT, **checkpoint}, tmp)
        except RuntimeError as error:  # torch's writer reports a full disk as "file write failed"
            raise OSError(f"{path}: cannot write the checkpoint ({error})") from None


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``, tensors onto the CPU, and check its layout:
    every field that is read has its type, and counts are >= 0 (``CheckpointError`` otherwise)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint there")
    _check_archive(path)
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols of files it then refuses
            warnings.simplefilter("ignore")
            checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    # A foreign file makes torch's unpickler raise almost anything (KeyError for a text file). Its
    # own message is not passed on: it suggests weights_only=False, which would run the file's code.
    except Exception as error:
        raise CheckpointError(f"{path}: not a loadable checkpoint: torch.load refuses it ({type(error).__name__}; "
                              f"a {FORMAT} checkpoint holds tensors and plain values only, and nothing else is "
                              "ever unpickled)") from None
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != FORMAT:
        found = checkpoint.get("format") if isinstance(checkpoint, dict) else type(checkpoint).__name__
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint (format {found!r})")
    _check_layout(checkpoint, _LAYOUT, str(path), "")
    _check_layout(checkpoint, _OPTIONAL_LAYOUT, str(path), "", required=False)
    _check_settings(checkpoint, path)
    for name, value in checkpoint["model"]["state"].items():
        if not isinstance(name, str) or not isinstance(value, torch.Tensor):
            raise CheckpointError(f"{path}: model.state[{name!r}] is not a named tensor")
    _check_weights(checkpoint, path)
    return checkpoint


def read_checkpoint(path: Path) -> Checkpoint:
    """``load_checkpoint``'s checked checkpoint as a ``Checkpoint``."""
    saved = load_checkpoint(path)
    model, data = saved["model"], saved["data"]
    return Checkpoint(model_name=model["name"], model_config=model["config"], state=model["state"],
                      optimizer=saved["optimizer"], train_config=saved["train_config"], data_location=data["location"],
                      config_hash=data["config_hash"], tofg=data["tofg"], progress=saved["progress"],
                      best=saved["best"])


def _check_archive(path: Path) -> None:
    """A checkpoint is the zip archive ``torch.save`` writes: every entry stored, not compressed.
    So what ``torch.load`` allocates for its records is bounded by the file's own size, where a
    deflated entry could claim any size."""
    try:
        with zipfile.ZipFile(path) as archive:
            entries = archive.infolist()
    except (zipfile.BadZipFile, OSError, ValueError) as error:
        raise CheckpointError(f"{path}: not a loadable checkpoint: not the zip archive torch.save writes "
                              f"({error})") from None
    size = path.stat().st_size
    bad = next((e for e in entries if e.compress_type != zipfile.ZIP_STORED or e.file_size > size), None)
    if bad is not None:
        raise CheckpointError(f"{path}: not a loadable checkpoint: entry {bad.filename!r} is compressed or claims "
                              f"{bad.file_size} bytes of a {size}-byte file (torch.save stores entries as they are)")


def _check_layout(value: dict[str, Any], layout: dict[str, Any], path: str, prefix: str,
                  required: bool = True) -> None:
    for key, kind in layout.items():
        where = f"{prefix}{key}"
        if key not in value:
            if not required:
                continue
            raise CheckpointError(f"{path}: no {where!r} in the checkpoint")
        field = value[key]
        if isinstance(kind, dict):
            if not isinstance(field, dict):
                raise CheckpointError(f"{path}: {where!r} is a {type(field).__name__}, not a dict")
            _check_layout(field, kind, path, f"{where}.", required)
        elif kind is float:
            if not isinstance(field, (int, float)) or isinstance(field, bool):
                raise CheckpointError(f"{path}: {where!r} is {field!r}, not a number")
        elif not isinstance(field, kind) or isinstance(field, bool) or (kind is int and field < 0):
            expected = "an int >= 0" if kind is int else kind.__name__
            raise CheckpointError(f"{path}: {where!r} is {field!r}, not {expected}")


def _check_settings(checkpoint: dict[str, Any], path: Path) -> None:
    """The settings a checkpoint's reader sizes things by are in their ranges: the TOFG config
    (simulate builds static maps of whole cities by it) and the training settings evaluate reads."""
    try:
        TofgConfig.from_dict(checkpoint["data"]["tofg"])
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: data.tofg: {error}") from None
    for key in _LAYOUT["train_config"]:
        if why := out_of_range(key, checkpoint["train_config"][key]):
            raise CheckpointError(f"{path}: train_config.{key} {why}")


def data_identity(location: str, manifest: Manifest) -> dict[str, Any]:
    """What a checkpoint records of its shards: where, the manifest's config hash, the TOFG config."""
    tofg = manifest.config.get("tofg")
    if not isinstance(tofg, dict):
        raise IncompatibleShards(f"{location}: the manifest's config has no 'tofg' section "
                                 "(not built by tofg-data build)")
    try:
        TofgConfig.from_dict(tofg)
    except (TypeError, ValueError) as error:
        raise IncompatibleShards(f"{location}: the manifest's config.tofg: {error}") from None
    return {"location": str(location), "config_hash": manifest.config_hash, "tofg": tofg}


def tofg_differences(trained: dict[str, Any], shards: dict[str, Any]) -> list[str]:
    """``field: trained X, shards Y`` for every TOFG config field that differs (or is only in one)."""
    def shown(config: dict[str, Any], key: str) -> str:
        return repr(config[key]) if key in config else "absent"

    return [f"{key}: trained {shown(trained, key)}, shards {shown(shards, key)}"
            for key in sorted(set(trained) | set(shards))
            if key not in trained or key not in shards or trained[key] != shards[key]]


def check_shards(checkpoint: Checkpoint, location: str, manifest: Manifest) -> None:
    """Refuse shards whose TOFG config differs from the one the checkpoint's model was trained on,
    naming each differing field (other build settings, e.g. shard size, may differ)."""
    ours = data_identity(location, manifest)["tofg"]
    differences = tofg_differences(checkpoint.tofg, ours)
    if differences:
        raise IncompatibleShards(f"{location} was built with another TOFG config than the model was trained on "
                                 f"({checkpoint.data_location}): " + "; ".join(differences))


def _meta_model(name: str, config: dict[str, Any] | None) -> nn.Module:
    """The model ``build_model`` makes, on the "meta" device: shapes without memory, and the global
    RNG left as it was (so a real build after it draws the same weights). ``ValueError`` for a
    config that is not a dict of valid settings, or a model over ``MAX_PARAMETERS``."""
    if config is not None and not isinstance(config, dict):
        raise ValueError(f"the model config is a {type(config).__name__}, not a JSON object of settings")
    check_depths(name, config)  # first: even a meta build takes time per block
    with torch.random.fork_rng(devices=[]), torch.device("meta"):
        model = build_model(name, config)
    parameters = sum(p.numel() for p in model.parameters())
    if parameters > MAX_PARAMETERS:
        raise ValueError(f"model {name!r} with config {config} would have {parameters:,} parameters; at most "
                         f"{MAX_PARAMETERS:,}")
    # a config may require the compiled edge kernel: say so now, not in a traceback at the first batch
    if getattr(model.config, "edge_kernel", None) == "fused" and not edge_kernel.available():
        raise ValueError(f"edge_kernel 'fused' cannot run here: {edge_kernel.unavailable_reason()} ('auto' runs "
                         "the torch form where the kernel is missing)")
    return model


def check_model(name: str, config: dict[str, Any] | None = None) -> None:
    """``ValueError`` unless ``config`` is a dict of valid settings of model ``name`` within
    ``MAX_PARAMETERS`` (checked on the meta device: nothing is allocated)."""
    _meta_model(name, config)


def bounded_model(name: str, config: dict[str, Any] | None = None) -> nn.Module:
    """``build_model(name, config)``, refused (``ValueError``) before anything is allocated if the
    config is not a dict or the model would have over ``MAX_PARAMETERS`` parameters."""
    _meta_model(name, config)
    return build_model(name, config)


def _check_weights(checkpoint: dict[str, Any], path: Path) -> None:
    """The checkpoint's model config builds (on the meta device) a model whose tensors have the
    names and shapes of its state, and whose parameters its optimizer state fits."""
    def fail(reason: str) -> CheckpointError:
        return CheckpointError(f"{path}: {reason}")

    name = checkpoint["model"]["name"]
    try:
        model = _meta_model(name, _saved_config(name, checkpoint["model"]["config"]))
    except ValueError as error:
        raise fail(f"model {name!r}: {error}") from None
    if differences := weight_differences(model, checkpoint["model"]["state"]):
        raise fail(f"the weights do not fit model {name!r} with its config: {differences}")
    params = [tuple(p.shape) for p in model.parameters()]
    groups, state = checkpoint["optimizer"]["param_groups"], checkpoint["optimizer"]["state"]
    if len(groups) != 1 or not isinstance(groups[0], dict) or groups[0].get("params") != list(range(len(params))):
        raise fail(f"the optimizer state does not hold one group of the model's {len(params)} parameters")
    for index, entry in state.items():
        if not isinstance(index, int) or not 0 <= index < len(params) or not isinstance(entry, dict):
            raise fail(f"the optimizer state names parameter {index!r}; the model has {len(params)}")
        if set(entry) != _ADAM_STATE or not all(isinstance(v, torch.Tensor) for v in entry.values()):
            raise fail(f"the optimizer state of parameter {index} is not Adam's {sorted(_ADAM_STATE)} tensors")
        for key, value in entry.items():
            if tuple(value.shape) != (() if key == "step" else params[index]):
                raise fail(f"the optimizer's {key} of parameter {index} is {tuple(value.shape)}, the parameter "
                           f"{params[index]}")


def weight_differences(model: nn.Module, state: dict[str, torch.Tensor]) -> str:
    """The tensors of ``state`` that ``model`` lacks, or has in another shape, and those it has
    and ``state`` lacks, as text ("" when the state fits)."""
    shapes = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    stored = {k: tuple(v.shape) for k, v in state.items()}
    differences = [f"{k}: model {shapes.get(k, 'absent')}, checkpoint {stored.get(k, 'absent')}"
                   for k in sorted(set(shapes) | set(stored)) if shapes.get(k) != stored.get(k)]
    more = f" and {len(differences) - 3} more" if len(differences) > 3 else ""
    return "; ".join(differences[:3]) + more


def load_weights(model: nn.Module, state: dict[str, torch.Tensor], where: Path) -> None:
    """Load ``state`` into ``model`` after checking that every tensor fits (``CheckpointError``
    naming ``where`` otherwise, instead of torch's RuntimeError)."""
    if differences := weight_differences(model, state):
        raise CheckpointError(f"{where}: the weights do not fit the model: {differences}")
    model.load_state_dict(state)


def _saved_config(name: str, config: dict[str, Any]) -> dict[str, Any]:
    # a config saved before a setting existed is of the only form there was then: "absolute" before
    # models had an ``output`` setting, and for TOFG-GAT the literal eq. 1 / eq. 2 before its
    # conditioning settings (the same weights read another way would predict something else)
    legacy = LITERAL_TOFG_GAT if name == "tofg-gat" else {}
    return {"output": "absolute", **legacy, **config}


def model_from_checkpoint(checkpoint: Checkpoint) -> nn.Module:
    """The model of a checkpoint read by ``read_checkpoint`` (which checked that its weights fit),
    built from its name and config, with its weights loaded."""
    model = build_model(checkpoint.model_name, checkpoint.saved_config)
    model.load_state_dict(checkpoint.state)
    return model
