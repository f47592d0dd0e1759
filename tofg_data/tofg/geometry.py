"""Vectorised planar geometry of the builder: rigid transforms, oriented rectangles, their exact
overlap area, and index helpers. Every function works on whole arrays at once."""

from __future__ import annotations

import numpy as np

# corner order of an oriented rectangle: counter-clockwise from rear right
_CORNER_SIGNS = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def to_frame(x: np.ndarray, y: np.ndarray, origin_x: float, origin_y: float,
             yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Points in the frame at (origin, yaw): x forward along yaw, y to the left."""
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = np.asarray(x) - origin_x, np.asarray(y) - origin_y
    return c * dx + s * dy, -s * dx + c * dy


def rotate(x: np.ndarray, y: np.ndarray, angle: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Vectors rotated counter-clockwise by ``angle``."""
    c, s = np.cos(angle), np.sin(angle)
    return c * x - s * y, s * x + c * y


def rectangle_corners(cx: np.ndarray, cy: np.ndarray, ux: np.ndarray, uy: np.ndarray,
                      length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(P, 4, 2) corners, counter-clockwise, of rectangles centred at c with unit axis u."""
    hl, hw = (np.asarray(length) / 2)[:, None], (np.asarray(width) / 2)[:, None]
    ax, ay = np.asarray(ux)[:, None], np.asarray(uy)[:, None]
    sl, sw = _CORNER_SIGNS[None, :, 0] * hl, _CORNER_SIGNS[None, :, 1] * hw
    x = np.asarray(cx)[:, None] + sl * ax - sw * ay
    y = np.asarray(cy)[:, None] + sl * ay + sw * ax
    return np.stack([x, y], axis=-1)


def separated(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P,) True where rectangles a[p] and b[p] ((P, 4, 2) corners) have a separating axis, i.e.
    their interiors are disjoint (separating axis theorem over the 4 edge normals)."""
    out = np.zeros(len(a), dtype=bool)
    for poly in (a, b):
        for e in (0, 1):  # rectangles: two distinct edge directions each
            nx = -(poly[:, e + 1, 1] - poly[:, e, 1])
            ny = poly[:, e + 1, 0] - poly[:, e, 0]
            pa = a[:, :, 0] * nx[:, None] + a[:, :, 1] * ny[:, None]
            pb = b[:, :, 0] * nx[:, None] + b[:, :, 1] * ny[:, None]
            out |= (pa.max(axis=1) <= pb.min(axis=1)) | (pb.max(axis=1) <= pa.min(axis=1))
    return out


def overlap_area(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P,) exact intersection areas of convex quadrilaterals a[p] and b[p] ((P, 4, 2) corners,
    counter-clockwise): a clipped by b's four edges (Sutherland-Hodgman), all pairs at once.

    A clipped polygon is held in 8 vertex slots (a quadrilateral cut by 4 half-planes has at most
    8), vertices first; slot 8 is scratch for the discarded."""
    p = len(a)
    rows, slots = np.arange(p), np.arange(8)[None, :]
    poly = np.zeros((p, 9, 2))
    poly[:, :4] = a
    count = np.full(p, 4)
    for e in range(4):
        start, direction = b[:, e], b[:, (e + 1) % 4] - b[:, e]
        v = poly[:, :8]
        # >= 0 on the inner (left) side of the clip edge
        side = direction[:, None, 0] * (v[:, :, 1] - start[:, None, 1]) \
            - direction[:, None, 1] * (v[:, :, 0] - start[:, None, 0])
        last = np.maximum(count - 1, 0)
        side_n, v_n = np.roll(side, -1, axis=1), np.roll(v, -1, axis=1)
        side_n[rows, last], v_n[rows, last] = side[:, 0], v[:, 0]  # the last vertex closes to the first
        valid = slots < count[:, None]
        inside = side >= 0
        crossing = valid & (inside != (side_n >= 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(crossing, side / (side - side_n), 0.0)
        cut = v + t[:, :, None] * (v_n - v)
        # each vertex emits itself (if inside), then the crossing point (if its edge crosses)
        keep = np.stack([valid & inside, crossing], axis=2).reshape(p, 16)
        candidates = np.stack([v, cut], axis=2).reshape(p, 16, 2)
        position = np.cumsum(keep, axis=1) - 1
        poly = np.zeros((p, 9, 2))
        poly[rows[:, None], np.where(keep & (position < 8), position, 8)] = candidates
        count = np.minimum(keep.sum(axis=1), 8)
    v = poly[:, :8]
    v_n = np.roll(v, -1, axis=1)
    v_n[rows, np.maximum(count - 1, 0)] = v[:, 0]
    cross = np.where(slots < count[:, None], v[:, :, 0] * v_n[:, :, 1] - v_n[:, :, 0] * v[:, :, 1], 0.0)
    return np.where(count >= 3, np.abs(cross.sum(axis=1)) / 2, 0.0)


def point_box_distance(px: np.ndarray, py: np.ndarray, cx: np.ndarray, cy: np.ndarray, yaw: np.ndarray,
                       length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Distance from points to oriented boxes (0 inside or on the boundary), element-wise."""
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = px - cx, py - cy
    lx, ly = np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)
    return np.hypot(np.maximum(lx - length / 2, 0.0), np.maximum(ly - width / 2, 0.0))


def expand_ranges(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Concatenation of arange(starts[i], starts[i] + lengths[i]) for all i, without a loop."""
    lengths = np.asarray(lengths, dtype=np.int64)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.cumsum(lengths) - lengths
    return np.repeat(np.asarray(starts, dtype=np.int64) - offsets, lengths) + np.arange(total, dtype=np.int64)


def group_first(keys: np.ndarray) -> np.ndarray:
    """Mask of the first element of each run of equal values in sorted ``keys``."""
    first = np.ones(len(keys), dtype=bool)
    first[1:] = keys[1:] != keys[:-1]
    return first
