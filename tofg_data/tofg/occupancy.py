"""Which occupant holds each node at a frame (docs/TOFG_SPEC.md §4, §10.5, §10.6): a segment's rectangle is
occupied by the boxes it overlaps with positive area; a contested one goes to the box nearest to
its centroid (0 inside), then to the smaller occupant index.

Candidate pairs come from a sweep over node midpoints sorted by x (circles of the rectangles'
half diagonals must meet), are pruned by the separating axis test, and only the survivors get
their exact overlap area."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.tofg.geometry import (expand_ranges, group_first, overlap_area, point_box_distance,
                                     rectangle_corners, separated)
from tofg_data.tofg.occupants import Occupants


@dataclass(frozen=True, eq=False)
class NodeRectangles:
    """The rectangles R_l of a sample's nodes, in the ego frame, with a sweep index over x."""

    x: np.ndarray  # midpoint
    y: np.ndarray
    ux: np.ndarray  # unit direction
    uy: np.ndarray
    length: np.ndarray
    width: np.ndarray
    by_x: np.ndarray  # node order by midpoint x
    sorted_x: np.ndarray
    max_radius: float  # largest half diagonal

    @classmethod
    def of(cls, x: np.ndarray, y: np.ndarray, vx: np.ndarray, vy: np.ndarray, width: np.ndarray) -> NodeRectangles:
        length = np.hypot(vx, vy)
        safe = np.where(length > 0, length, 1.0)
        by_x = np.argsort(x, kind="stable")
        radius = np.hypot(length, width) / 2
        return cls(x=x, y=y, ux=np.where(length > 0, vx / safe, 1.0), uy=np.where(length > 0, vy / safe, 0.0),
                   length=length, width=width, by_x=by_x, sorted_x=x[by_x],
                   max_radius=float(radius.max()) if len(radius) else 0.0)

    def __len__(self) -> int:
        return len(self.x)


def occupy(nodes: NodeRectangles, occ: Occupants, frames: int, overlap_area_m2: float) -> np.ndarray:
    """(frames, N) position in ``occ`` of each node's occupant at each frame, -1 where none (all
    frames in one pass: the same nodes, the occupants of every frame)."""
    owner = np.full((frames, len(nodes)), -1, dtype=np.int64)
    if len(nodes) == 0 or len(occ) == 0:
        return owner
    occ_radius = np.hypot(occ.length, occ.width) / 2
    reach = occ_radius + nodes.max_radius
    lo = np.searchsorted(nodes.sorted_x, occ.x - reach, side="left")
    hi = np.searchsorted(nodes.sorted_x, occ.x + reach, side="right")
    o = np.repeat(np.arange(len(occ)), hi - lo)
    n = nodes.by_x[expand_ranges(lo, hi - lo)]
    node_radius = np.hypot(nodes.length[n], nodes.width[n]) / 2
    near = np.hypot(nodes.x[n] - occ.x[o], nodes.y[n] - occ.y[o]) < node_radius + occ_radius[o]
    o, n = o[near], n[near]
    rect = rectangle_corners(nodes.x[n], nodes.y[n], nodes.ux[n], nodes.uy[n], nodes.length[n], nodes.width[n])
    box = rectangle_corners(occ.x[o], occ.y[o], np.cos(occ.yaw[o]), np.sin(occ.yaw[o]), occ.length[o], occ.width[o])
    touching = ~separated(rect, box)
    o, n, rect, box = o[touching], n[touching], rect[touching], box[touching]
    hit = overlap_area(rect, box) > overlap_area_m2
    o, n = o[hit], n[hit]
    dist = point_box_distance(nodes.x[n], nodes.y[n], occ.x[o], occ.y[o], occ.yaw[o], occ.length[o], occ.width[o])
    slot = occ.frame[o] * len(nodes) + n
    best = np.lexsort((occ.index[o], dist, slot))
    best = best[group_first(slot[best])]
    owner.reshape(-1)[slot[best]] = o[best]
    return owner
