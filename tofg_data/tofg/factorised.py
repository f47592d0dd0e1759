"""The factorised storage form of a sample (TOFG_SPEC.md 8): what repeats across the T frames is kept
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

import numpy as np

from tofg_data.tofg.sample import FEATURE, NODE_FEATURES, TENSORS, EdgeType

STATIC_COLUMNS = [FEATURE[c] for c in ("mid_x", "mid_y", "vec_x", "vec_y", "on_route")]
OCCUPANT_COLUMNS = [FEATURE[c] for c in ("flow_vx", "flow_vy", "flow_yaw", "flow_yaw_rate", "occupant_is_ego")]
LIGHT_COLUMNS = slice(FEATURE["tl_red"], FEATURE["tl_none"] + 1)
FACTORISED = ("static_nodes", "frame_time_s", "lights", "occupied_index", "occupied_values", "static_edge_index",
              "static_edge_type", "dynamic_edge_index", "dynamic_edge_type")
_MATERIAL = ("node_features", "edge_index", "edge_type")


def is_factorised(stored: dict[str, np.ndarray]) -> bool:
    return "static_nodes" in stored


def factorise(sample: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The factorised form; ValueError if the sample is not one the builder makes (static part not
    repeated in every frame), so nothing that would not round-trip is ever stored."""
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
    restored = materialise(stored)
    if not all(np.array_equal(restored[k], sample[k]) for k in _MATERIAL):
        raise ValueError("sample does not factorise exactly (edges not repeated per frame)")
    return stored


def materialise(stored: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The tensors of ``sample.TENSORS`` from a factorised form (a materialised one passes through)."""
    if not is_factorised(stored):
        return stored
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
