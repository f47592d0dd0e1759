"""Temporal edges between consecutive frames (docs/TOFG_SPEC.md §7, §10.11): every node an occupant holds
at frame k gets one edge from the nearest node it held at k - 1, comparing positions relative to
the occupant (its own frame at each time), so the edge follows the occupant's motion."""

from __future__ import annotations

import numpy as np

from tofg_data.tofg.geometry import expand_ranges, group_first, to_frame
from tofg_data.tofg.occupants import Occupants


def temporal_edges(owner_prev: np.ndarray, owner_cur: np.ndarray, occ: Occupants, node_x: np.ndarray,
                   node_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(src at k - 1, dst at k) frame-local node indices, sorted by dst; ``owner_*`` index ``occ``."""
    prev_nodes, cur_nodes = np.flatnonzero(owner_prev >= 0), np.flatnonzero(owner_cur >= 0)
    prev_id, cur_id = occ.index[owner_prev[prev_nodes]], occ.index[owner_cur[cur_nodes]]
    px, py = _relative(prev_nodes, owner_prev, occ, node_x, node_y)
    cx, cy = _relative(cur_nodes, owner_cur, occ, node_x, node_y)
    by_id = np.lexsort((prev_nodes, prev_id))  # previous nodes grouped by occupant, ascending
    prev_sorted_id = prev_id[by_id]
    lo = np.searchsorted(prev_sorted_id, cur_id, side="left")
    hi = np.searchsorted(prev_sorted_id, cur_id, side="right")
    has = hi > lo  # the occupant held nodes at k - 1 too
    lo, hi, cur_nodes, cx, cy = lo[has], hi[has], cur_nodes[has], cx[has], cy[has]
    owner = np.repeat(np.arange(len(cur_nodes)), hi - lo)
    cand = by_id[expand_ranges(lo, hi - lo)]
    if len(cand) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    dist = np.hypot(px[cand] - cx[owner], py[cand] - cy[owner])
    # candidates of a node run in ascending previous-node order: the first at the group's minimum
    # distance is the nearest with ties to the smaller index
    group_start = np.cumsum(hi - lo) - (hi - lo)
    at_min = np.flatnonzero(dist == np.minimum.reduceat(dist, group_start)[owner])
    best = at_min[group_first(owner[at_min])]
    return prev_nodes[cand[best]], cur_nodes[owner[best]]


def _relative(nodes: np.ndarray, owner: np.ndarray, occ: Occupants, x: np.ndarray, y: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    o = owner[nodes]
    return to_frame(x[nodes], y[nodes], occ.x[o], occ.y[o], occ.yaw[o])
