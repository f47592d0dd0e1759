"""What one built sample holds (docs/TOFG_SPEC.md §8): names, dtypes and layouts of its tensors,
the node feature columns and the edge type codes."""

from __future__ import annotations

import json
from enum import IntEnum

import numpy as np

from tofg_data.atomic_files import json_text

NODE_FEATURES = (
    "mid_x", "mid_y", "vec_x", "vec_y", "occupied", "flow_vx", "flow_vy", "flow_yaw", "flow_yaw_rate",
    "tl_red", "tl_yellow", "tl_green", "tl_none", "on_route", "occupant_is_ego", "time_s",
)
FEATURE = {name: i for i, name in enumerate(NODE_FEATURES)}

# baseline lane graph node columns [added]: LaneGCN-style nodes with traffic-light and route flags
LANE_FEATURES = ("mid_x", "mid_y", "vec_x", "vec_y", "tl_red", "tl_yellow", "tl_green", "tl_none", "on_route",
                 "is_connector")
# agent history columns, ego frame at t0 (docs/TOFG_SPEC.md §8)
AGENT_FEATURES = ("x", "y", "yaw", "vx", "vy", "length", "width")


class EdgeType(IntEnum):
    """Edge type codes (docs/TOFG_SPEC.md §10.12)."""

    SUCC_1 = 0
    SUCC_2 = 1
    SUCC_3 = 2
    SUCC_4 = 3
    PRED_1 = 4
    PRED_2 = 5
    PRED_3 = 6
    PRED_4 = 7
    LEFT = 8
    RIGHT = 9
    INTERACT = 10
    TEMPORAL = 11


def succ(n: int) -> EdgeType:
    return EdgeType(EdgeType.SUCC_1 + n - 1)


def pred(n: int) -> EdgeType:
    return EdgeType(EdgeType.PRED_1 + n - 1)


# tensor name -> (dtype, layout); every sample holds exactly these, in this order
TENSORS: dict[str, tuple[np.dtype, str]] = {
    "node_features": (np.dtype(np.float32), "(T*N, 16): node k*N + i is segment i at frame k (0 = oldest)"),
    "edge_index": (np.dtype(np.int32), "(2, E): src, dst"),
    "edge_type": (np.dtype(np.uint8), "(E,): EdgeType, edges sorted by (type, src, dst)"),
    "ego_nodes": (np.dtype(np.int32), "(K,): nodes the ego occupies at the current frame, ascending"),
    "target": (np.dtype(np.float32), "(12, 3): ego future x, y, yaw in the ego frame at t0"),
    "agent_history": (np.dtype(np.float32), "(A, T, 7): AGENT_FEATURES, ego first, then tracks by token"),
    "agent_valid": (np.dtype(np.bool_), "(A, T): observed at that history frame"),
    "lane_features": (np.dtype(np.float32), "(L, 10): LANE_FEATURES of the coarse lane graph at t0"),
    "lane_edge_index": (np.dtype(np.int32), "(2, El): coarse lane graph edges"),
    "lane_edge_type": (np.dtype(np.uint8), "(El,): SUCC_1, PRED_1, LEFT, RIGHT; sorted by (type, src, dst)"),
    "lane_ids": (np.dtype(np.int64), "(L,): map lane / connector id of each coarse node (polylines)"),
    "provenance": (np.dtype(np.uint8), "UTF-8 JSON: log, anchor_token, anchor_timestamp_us, location, kind"),
}


def encode_provenance(**fields: object) -> np.ndarray:
    """Provenance as the UTF-8 bytes of sorted-key JSON (shards hold tensors only)."""
    return np.frombuffer(json_text(fields, sort_keys=True).encode(), dtype=np.uint8).copy()


def decode_provenance(data: np.ndarray) -> dict:
    return json.loads(bytes(np.asarray(data, dtype=np.uint8)).decode())
