"""Traffic-light one-hot of segments at a frame (docs/TOFG_SPEC.md §5, §10.9): red, yellow, green, none."""

from __future__ import annotations

import numpy as np

from tofg_data.scenes.scene_log import SceneLog

NONE = 3  # column of "none"; statuses red 0, yellow 1, green 2 index their own columns, unknown -> none


def light_one_hot(log: SceneLog, frame: int, lane_id: np.ndarray, is_connector: np.ndarray) -> np.ndarray:
    """(N, 4) one-hot from the frame's statuses of each connector segment's connector (the first
    row if a connector has several); lane segments, unknown and unlisted connectors are none."""
    lo, hi = log.light_start[frame], log.light_start[frame + 1]
    connector, first = np.unique(log.light_connector_id[lo:hi], return_index=True)
    status = np.minimum(log.light_status[lo:hi][first], NONE)
    column = np.full(len(lane_id), NONE, dtype=np.int64)
    if len(connector):
        pos = np.minimum(np.searchsorted(connector, lane_id), len(connector) - 1)
        listed = is_connector & (connector[pos] == lane_id)
        column[listed] = status[pos[listed]]
    out = np.zeros((len(lane_id), 4))
    out[np.arange(len(lane_id)), column] = 1.0
    return out
