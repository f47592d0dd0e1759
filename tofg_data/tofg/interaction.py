"""Vehicle-interaction edges of one frame (TOFG_SPEC.md 6, 10.7): occupants A, B with centres closer
than the interaction radius, each holding nodes, pair their nodes rear to front."""

from __future__ import annotations

import numpy as np

from tofg_data.tofg.geometry import expand_ranges
from tofg_data.tofg.occupants import Occupants


def interaction_edges(owner: np.ndarray, occ: Occupants, node_x: np.ndarray, node_y: np.ndarray,
                      radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(src, dst) node pairs, both directions: for each pair of occupants, their won nodes ordered by
    the longitudinal coordinate in the occupant's own frame (ties: node index), first m = min of the
    two counts paired in order."""
    nodes = np.flatnonzero(owner >= 0)
    o = owner[nodes]
    lon = (node_x[nodes] - occ.x[o]) * np.cos(occ.yaw[o]) + (node_y[nodes] - occ.y[o]) * np.sin(occ.yaw[o])
    order = np.lexsort((nodes, lon, o))
    ranked = nodes[order]
    count = np.bincount(o, minlength=len(occ))
    start = np.cumsum(count) - count
    active = np.flatnonzero(count > 0)  # ascending position = ascending occupant index
    i, j = np.triu_indices(len(active), k=1)
    a, b = active[i], active[j]
    close = np.hypot(occ.x[a] - occ.x[b], occ.y[a] - occ.y[b]) < radius_m
    a, b = a[close], b[close]
    m = np.minimum(count[a], count[b])
    k = expand_ranges(np.zeros(len(m), dtype=np.int64), m)
    ua = ranked[np.repeat(start[a], m) + k]
    ub = ranked[np.repeat(start[b], m) + k]
    return np.concatenate([ua, ub]), np.concatenate([ub, ua])
