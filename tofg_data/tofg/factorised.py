"""The factorised storage form of a sample (docs/TOFG_SPEC.md §8): what repeats across the T frames is kept
once, what is mostly zero is kept sparse, and ``materialise`` gives back exactly the tensors of
``sample.TENSORS``, bit for bit.

Stored instead of ``node_features``, ``edge_index`` and ``edge_type``:

- ``static_nodes`` (N, 5) float32: mid_x, mid_y, vec_x, vec_y, on_route (the same in every frame)
- ``frame_time_s`` (T,) float32
- ``lights`` (T, N) uint8: the hot column of tl_red .. tl_none
- ``occupied_index`` (K,) int32: occupied nodes k * N + i, ascending
- ``occupied_values`` (K, 5) float32: flow_vx, flow_vy, flow_yaw, flow_yaw_rate, occupant_is_ego
- ``static_edge_index`` (2, Es) int32 / ``static_edge_type`` (Es,) uint8: the map edges of one frame
- ``dynamic_edge_index`` (2, Ed) int32 / ``dynamic_edge_type`` (Ed,) uint8: interaction, temporal
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from tofg_data.tofg.errors import SampleFormatError
from tofg_data.tofg.sample import AGENT_FEATURES, FEATURE, LANE_FEATURES, NODE_FEATURES, TENSORS, EdgeType

STATIC_COLUMNS = [FEATURE[c] for c in ("mid_x", "mid_y", "vec_x", "vec_y", "on_route")]
OCCUPANT_COLUMNS = [FEATURE[c] for c in ("flow_vx", "flow_vy", "flow_yaw", "flow_yaw_rate", "occupant_is_ego")]
LIGHT_COLUMNS = slice(FEATURE["tl_red"], FEATURE["tl_none"] + 1)
_MATERIAL = ("node_features", "edge_index", "edge_type")

# The most bytes the tensors of one materialised sample may take: by default the format's limit on
# one decoded record (tofg_data/shards/format.py MAX_SAMPLE_BYTES), so a factorised sample can never
# describe more than the materialised storage could have held. TOFG_MAX_SAMPLE_MB lowers or raises it.
MAX_SAMPLE_MB_ENV = "TOFG_MAX_SAMPLE_MB"
DEFAULT_MAX_SAMPLE_BYTES = 1 << 28
# stored dtype and (dimension names) of each factorised tensor; a name fixed by an int is that size
_FACTORISED_LAYOUT: dict[str, tuple[np.dtype, tuple[str | int, ...]]] = {
    "static_nodes": (np.dtype(np.float32), ("N", len(STATIC_COLUMNS))),
    "frame_time_s": (np.dtype(np.float32), ("T",)),
    "lights": (np.dtype(np.uint8), ("T", "N")),
    "occupied_index": (np.dtype(np.int32), ("K",)),
    "occupied_values": (np.dtype(np.float32), ("K", len(OCCUPANT_COLUMNS))),
    "static_edge_index": (np.dtype(np.int32), (2, "Es")),
    "static_edge_type": (np.dtype(np.uint8), ("Es",)),
    "dynamic_edge_index": (np.dtype(np.int32), (2, "Ed")),
    "dynamic_edge_type": (np.dtype(np.uint8), ("Ed",)),
}
# the same for the materialised tensors (sample.TENSORS); M = T * N nodes of all frames
_MATERIAL_LAYOUT: dict[str, tuple[str | int, ...]] = {
    "node_features": ("M", len(NODE_FEATURES)), "edge_index": (2, "E"), "edge_type": ("E",),
    "ego_nodes": ("Ke",), "target": ("F", 3), "agent_history": ("A", "T", len(AGENT_FEATURES)),
    "agent_valid": ("A", "T"), "lane_features": ("L", len(LANE_FEATURES)), "lane_edge_index": (2, "El"),
    "lane_edge_type": ("El",), "lane_ids": ("L",), "provenance": ("P",),
}


def max_sample_bytes() -> int:
    """The limit on one materialised sample's bytes: ``$TOFG_MAX_SAMPLE_MB`` MiB, else 256 MiB."""
    text = os.environ.get(MAX_SAMPLE_MB_ENV)
    if not text:
        return DEFAULT_MAX_SAMPLE_BYTES
    try:
        mb = float(text)
    except ValueError:
        mb = math.nan
    if not 0 < mb < 1 << 40:
        raise ValueError(f"${MAX_SAMPLE_MB_ENV} is {text!r}, not a positive number of MiB")
    return int(mb * (1 << 20))


def _shapes(stored: dict[str, np.ndarray], layout: dict[str, tuple[np.dtype, tuple[str | int, ...]]]) -> dict[str, int]:
    """Check that every tensor of ``layout`` is there with its dtype and rank, and that the sizes its
    dimension names share agree; return the size of each name."""
    sizes: dict[str, int] = {}
    for name, (dtype, dims) in layout.items():
        value = stored.get(name)
        if not isinstance(value, np.ndarray):
            raise SampleFormatError(f"tensor {name!r} is missing")
        if value.dtype != dtype or value.ndim != len(dims):
            raise SampleFormatError(f"tensor {name!r} is {value.dtype} {value.shape}; a sample holds "
                                    f"{dtype} of {len(dims)} dimensions {dims}")
        for dim, size in zip(dims, value.shape):
            expected = dim if isinstance(dim, int) else sizes.setdefault(dim, size)
            if size != expected:
                raise SampleFormatError(f"tensor {name!r} has shape {value.shape}: dimension {dim} is {expected} "
                                        "elsewhere in the sample")
    return sizes


def _in_range(stored: dict[str, np.ndarray], name: str, low: int, high: int) -> None:
    values = stored[name]
    if values.size and (int(values.min()) < low or int(values.max()) >= high):
        raise SampleFormatError(f"tensor {name!r} holds values outside [{low}, {high})")


def _finite(stored: dict[str, np.ndarray], names: tuple[str, ...]) -> None:
    bad = next((n for n in names if not np.isfinite(stored[n]).all()), None)
    if bad is not None:
        raise SampleFormatError(f"tensor {bad!r} holds NaN or infinity")


def _check_common(stored: dict[str, np.ndarray], sizes: dict[str, int], frames: int | None,
                  future_steps: int | None) -> None:
    """The checks shared by both forms, on the tensors that pass through materialise unchanged."""
    if sizes["T"] < 1:
        raise SampleFormatError("no history frames")
    for name, size, expected in (("history frames", sizes["T"], frames), ("future steps", sizes["F"], future_steps)):
        if expected is not None and size != expected:
            raise SampleFormatError(f"{size} {name}; the shard set's TOFG config has {expected}")
    if sizes["A"] < 1:
        raise SampleFormatError("no agent rows: the ego's comes first in every sample")
    _in_range(stored, "lane_edge_index", 0, sizes["L"])
    _in_range(stored, "lane_edge_type", 0, len(EdgeType))
    _finite(stored, ("target", "agent_history", "lane_features"))
    try:
        provenance = json.loads(stored["provenance"].tobytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        provenance = None
    if not isinstance(provenance, dict):
        raise SampleFormatError("tensor 'provenance' is not the UTF-8 JSON of an object")


def _check_size(nbytes: int, limit: int) -> None:
    if nbytes > limit:
        raise SampleFormatError(f"materialised, the sample would take {nbytes} bytes; the limit is {limit} "
                                f"(${MAX_SAMPLE_MB_ENV})")


def check_materialised(sample: dict[str, np.ndarray], max_bytes: int | None = None, *, frames: int | None = None,
                       future_steps: int | None = None) -> None:
    """Refuse (``SampleFormatError``) a materialised sample that training could not use as it is:
    every tensor of ``sample.TENSORS`` with its dtype and a shape that agrees with the others
    (T frames of N nodes, F future steps; ``frames`` and ``future_steps`` if given), every index
    in range, every float finite, the provenance an object, and at most ``max_bytes`` (default
    ``max_sample_bytes()``) in all."""
    sizes = _shapes(sample, {name: (dtype, _MATERIAL_LAYOUT[name]) for name, (dtype, _) in TENSORS.items()})
    _check_size(sum(sample[name].nbytes for name in TENSORS), max_sample_bytes() if max_bytes is None else max_bytes)
    if sizes["T"] and sizes["M"] % sizes["T"]:
        raise SampleFormatError(f"{sizes['M']} nodes are not a whole number of nodes for each of {sizes['T']} frames")
    _in_range(sample, "edge_index", 0, sizes["M"])
    _in_range(sample, "edge_type", 0, len(EdgeType))
    _in_range(sample, "ego_nodes", 0, sizes["M"])
    _finite(sample, ("node_features",))
    _check_common(sample, sizes, frames, future_steps)


def _check_factorised(stored: dict[str, np.ndarray], max_bytes: int, frames: int | None,
                      future_steps: int | None) -> None:
    """Refuse a factorised form that ``materialise`` could not expand exactly within ``max_bytes``:
    checked from its shapes alone before anything is allocated, then its values."""
    passed_through = {name: (dtype, _MATERIAL_LAYOUT[name]) for name, (dtype, _) in TENSORS.items()
                      if name not in _MATERIAL}
    sizes = _shapes(stored, {**_FACTORISED_LAYOUT, **passed_through})
    t, n, edges = sizes["T"], sizes["N"], sizes["Es"] * sizes["T"] + sizes["Ed"]
    rest = sum(stored[name].nbytes for name in TENSORS if name not in _MATERIAL)
    # node_features (T N, 16) float32, edge_index (2, E) int32 and edge_type (E,) uint8
    _check_size(t * n * len(NODE_FEATURES) * 4 + edges * 9 + rest, max_bytes)
    _in_range(stored, "lights", 0, LIGHT_COLUMNS.stop - LIGHT_COLUMNS.start)
    occupied = stored["occupied_index"]
    _in_range(stored, "occupied_index", 0, t * n)
    if occupied.size > 1 and not (np.diff(occupied) > 0).all():
        raise SampleFormatError("tensor 'occupied_index' is not strictly ascending")
    _in_range(stored, "static_edge_index", 0, n)
    _in_range(stored, "static_edge_type", 0, EdgeType.INTERACT)
    if stored["static_edge_type"].size > 1 and not (np.diff(stored["static_edge_type"]) >= 0).all():
        raise SampleFormatError("tensor 'static_edge_type' is not sorted")
    _in_range(stored, "dynamic_edge_index", 0, t * n)
    _in_range(stored, "dynamic_edge_type", EdgeType.INTERACT, EdgeType.TEMPORAL + 1)
    _in_range(stored, "ego_nodes", 0, t * n)
    _finite(stored, ("static_nodes", "frame_time_s", "occupied_values"))
    _check_common(stored, sizes, frames, future_steps)


def is_factorised(stored: dict[str, np.ndarray]) -> bool:
    return "static_nodes" in stored


def factorise(sample: dict[str, np.ndarray], max_bytes: int | None = None) -> dict[str, np.ndarray]:
    """The factorised form; ValueError if the sample is not one the builder makes (static part not
    repeated in every frame), so nothing that would not round-trip is ever stored, or if the
    sample would not pass ``materialise`` (``max_bytes`` as there)."""
    t = sample["agent_valid"].shape[1]
    x = sample["node_features"]
    n = len(x) // t
    frames = x.reshape(t, n, len(NODE_FEATURES))
    static = frames[0][:, STATIC_COLUMNS]
    if not np.array_equal(frames[:, :, STATIC_COLUMNS], np.broadcast_to(static, (t, n, len(STATIC_COLUMNS)))):
        raise ValueError("node positions or route flags differ between frames: not a TOFG sample")
    occupied = np.flatnonzero(x[:, FEATURE["occupied"]] > 0)
    etype, src = sample["edge_type"], sample["edge_index"][0]
    static_mask = (etype < EdgeType.INTERACT) & (src < n)
    out = {
        "static_nodes": np.ascontiguousarray(static),
        "frame_time_s": np.ascontiguousarray(frames[:, 0, FEATURE["time_s"]]) if n else np.zeros(t, np.float32),
        "lights": np.argmax(frames[:, :, LIGHT_COLUMNS], axis=2).astype(np.uint8),
        "occupied_index": occupied.astype(np.int32),
        "occupied_values": np.ascontiguousarray(x[occupied][:, OCCUPANT_COLUMNS]),
        "static_edge_index": np.ascontiguousarray(sample["edge_index"][:, static_mask]),
        "static_edge_type": etype[static_mask],
        "dynamic_edge_index": np.ascontiguousarray(sample["edge_index"][:, etype >= EdgeType.INTERACT]),
        "dynamic_edge_type": etype[etype >= EdgeType.INTERACT],
    }
    rest = {k: v for k, v in sample.items() if k not in _MATERIAL}
    stored = {**out, **rest}
    restored = materialise(stored, max_bytes)
    if not all(np.array_equal(restored[k], sample[k]) for k in _MATERIAL):
        raise ValueError("sample does not factorise exactly (edges not repeated per frame)")
    return stored


def materialise(stored: dict[str, np.ndarray], max_bytes: int | None = None, *, frames: int | None = None,
                future_steps: int | None = None) -> dict[str, np.ndarray]:
    """The tensors of ``sample.TENSORS`` from a factorised form (a materialised one passes through,
    checked by ``check_materialised``). Stored tensors are untrusted: every shape, index and value
    is checked (``frames`` and ``future_steps``, if given, too), and the output's size bounded by
    ``max_bytes`` (default ``max_sample_bytes()``), before anything is allocated; a sample that
    fails raises ``SampleFormatError``."""
    limit = max_sample_bytes() if max_bytes is None else max_bytes
    if not is_factorised(stored):
        check_materialised(stored, limit, frames=frames, future_steps=future_steps)
        return stored
    _check_factorised(stored, limit, frames, future_steps)
    static, lights = stored["static_nodes"], stored["lights"]
    t, n = lights.shape
    x = np.zeros((t, n, len(NODE_FEATURES)), dtype=np.float32)
    x[:, :, STATIC_COLUMNS] = static[None]
    x[:, :, FEATURE["time_s"]] = stored["frame_time_s"][:, None]
    x[:, :, LIGHT_COLUMNS][np.arange(t)[:, None], np.arange(n)[None, :], lights] = 1.0
    x = x.reshape(t * n, len(NODE_FEATURES))
    occupied = stored["occupied_index"]
    x[occupied, FEATURE["occupied"]] = 1.0
    x[np.ix_(occupied, OCCUPANT_COLUMNS)] = stored["occupied_values"]

    s_index, s_type = stored["static_edge_index"], stored["static_edge_type"]
    offsets = np.arange(t, dtype=np.int32) * n
    bounds = np.searchsorted(s_type, np.arange(EdgeType.INTERACT + 1))
    index_parts, type_parts = [], []
    for kind in range(EdgeType.INTERACT):  # per type: the frame-0 edges shifted to every frame
        block = s_index[:, bounds[kind]:bounds[kind + 1]]
        index_parts.append((block[:, None, :] + offsets[None, :, None]).reshape(2, -1))
        type_parts.append(np.full(block.shape[1] * t, kind, dtype=np.uint8))
    index_parts.append(stored["dynamic_edge_index"])
    type_parts.append(stored["dynamic_edge_type"])
    out = {"node_features": x, "edge_index": np.concatenate(index_parts, axis=1).astype(np.int32),
           "edge_type": np.concatenate(type_parts)}
    return {name: out[name] if name in out else stored[name] for name in TENSORS}


def materialiser(config: Mapping[str, Any]) -> Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]:
    """``materialise`` for the samples of a shard set whose manifest config is ``config``: with the
    frames and future steps of its ``tofg`` section (when it has one), so that any two samples
    that pass batch together. Picklable, for DataLoader workers."""
    tofg = config.get("tofg")
    tofg = tofg if isinstance(tofg, dict) else {}
    fixed = {key: tofg[field] for key, field in (("frames", "history_frames"), ("future_steps", "future_steps"))
             if type(tofg.get(field)) is int}
    # the limit read once, here: a bad $TOFG_MAX_SAMPLE_MB is one error, not one per sample
    return functools.partial(materialise, max_bytes=max_sample_bytes(), **fixed)


def training_problems(manifest: Any, splits: tuple[str, ...] = ("train", "val")) -> list[str]:
    """What training needs of a shard set's ``manifest`` (a ``shards.manifest.Manifest``) beyond its
    shards' contents, one reason per thing missing: its config's ``tofg`` section is a valid TOFG
    config (the one the samples and any checkpoint trained on them are read with), and each of
    ``splits`` holds samples. ``tofg-data verify`` reports these, and ``tofg-model train`` refuses
    a set with any, so a set that verify passes can be trained on."""
    from tofg_data.tofg.config import TofgConfig

    problems = []
    tofg = manifest.config.get("tofg") if isinstance(manifest.config, dict) else None
    if not isinstance(tofg, dict):
        problems.append(f"config.tofg is {type(tofg).__name__ if tofg is not None else 'missing'}, not a JSON "
                        "object of TOFG config fields (not built by tofg-data build)")
    else:
        try:
            TofgConfig.from_dict(tofg)
        except (TypeError, ValueError) as exc:
            problems.append(f"config.tofg: {exc}")
    for split in splits:
        if not sum(s.samples for s in manifest.shards if s.split == split):
            problems.append(f"no samples in a {split!r} split, which training reads (splits: "
                            f"{', '.join(manifest.splits) or 'none'})")
    return problems
