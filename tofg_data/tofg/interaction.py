"""Vehicle-interaction edges (docs/TOFG_SPEC.md §6, §10.7): within a frame, occupants A, B with centres
closer than the interaction radius, each holding nodes, pair their nodes rear to front."""

from __future__ import annotations

import numpy as np

from tofg_data.tofg.geometry import expand_ranges
from tofg_data.tofg.occupants import Occupants


def interaction_edges(owner: np.ndarray, occ: Occupants, node_x: np.ndarray, node_y: np.ndarray,
                      radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(src, dst) over all frames (node k * N + i), both directions. ``owner`` (T, N) indexes
    ``occ``. For each pair of occupants of a frame: their won nodes ordered by the longitudinal
    coordinate in the occupant's own frame (ties: node index), first m = min of the counts paired."""
    n = owner.shape[1]
    flat = owner.reshape(-1)
    nodes = np.flatnonzero(flat >= 0)  # k * N + i
    o = flat[nodes]
    local = nodes % n
    lon = (node_x[local] - occ.x[o]) * np.cos(occ.yaw[o]) + (node_y[local] - occ.y[o]) * np.sin(occ.yaw[o])
    ranked = nodes[np.lexsort((local, lon, o))]
    count = np.bincount(o, minlength=len(occ))
    start = np.cumsum(count) - count
    active = np.flatnonzero(count > 0)  # occupants holding nodes, by frame then occupant index
    # every later active occupant of the same frame is a partner
    frame = occ.frame[active]
    frame_end = np.searchsorted(frame, frame, side="right")
    partners = frame_end - np.arange(len(active)) - 1
    a = np.repeat(active, partners)
    b = active[expand_ranges(np.arange(len(active)) + 1, partners)]
    close = np.hypot(occ.x[a] - occ.x[b], occ.y[a] - occ.y[b]) < radius_m
    a, b = a[close], b[close]
    m = np.minimum(count[a], count[b])
    k = expand_ranges(np.zeros(len(m), dtype=np.int64), m)
    ua = ranked[np.repeat(start[a], m) + k]
    ub = ranked[np.repeat(start[b], m) + k]
    return np.concatenate([ua, ub]), np.concatenate([ub, ua])
