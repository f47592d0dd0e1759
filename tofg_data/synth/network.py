"""The city's lanes and connectors as flat arrays, for vectorised simulation.

Every centerline is one slice of a concatenated point array. A position ``(object, s)`` is found by
one ``searchsorted`` over all objects at once: each object's arc lengths are shifted by a base
offset so the objects' ranges never overlap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.synth import polyline as pl
from tofg_data.synth.city import CONTROL_NONE, CONTROL_SIGNAL, CONTROL_STOP, City, STOP_LINE_SETBACK_M

CONTROL_CODES = {CONTROL_NONE: 0, CONTROL_SIGNAL: 1, CONTROL_STOP: 2}
MOVEMENT_CODES = {"": 0, "straight": 1, "left": 2, "right": 3}
LATERAL_ACCEL_MPS2 = 2.0  # comfortable cornering; sets the speed through each connector


@dataclass
class Polylines:
    """Many polylines in one array, with vectorised point lookup by (index, arc length)."""

    points: np.ndarray  # (K, 2)
    start: np.ndarray  # (M,) first vertex of each polyline
    end: np.ndarray  # (M,) one past the last vertex
    length: np.ndarray  # (M,)
    tangent: np.ndarray  # (K, 2) unit tangent at each vertex (mean of the adjacent segments)
    _key: np.ndarray  # (K,) arc length + base offset of the polyline
    _base: np.ndarray  # (M,)

    @classmethod
    def from_list(cls, lines: list[np.ndarray]) -> Polylines:
        cums = [pl.arc_length(p) for p in lines]
        length = np.array([c[-1] for c in cums])
        base = np.concatenate([[0.0], np.cumsum(length + 10.0)[:-1]])
        sizes = np.array([len(p) for p in lines])
        start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        key = np.concatenate([c + b for c, b in zip(cums, base)])
        tangent = np.vstack([pl.left_normals(p) @ np.array([[0.0, -1.0], [1.0, 0.0]]) for p in lines])
        return cls(np.vstack(lines), start, start + sizes, length, tangent, key, base)

    def locate(self, index: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) at arc length ``s`` (clipped to the line) along polylines ``index``.

        Heading blends the vertex tangents, so it turns smoothly along a curve instead of
        jumping at each vertex.
        """
        s = np.clip(s, 0.0, self.length[index])
        q = self._base[index] + s
        i = np.searchsorted(self._key, q, side="right") - 1
        i = np.clip(i, self.start[index], self.end[index] - 2)
        p0, p1 = self.points[i], self.points[i + 1]
        span = self._key[i + 1] - self._key[i]
        t = ((q - self._key[i]) / np.where(span > 0, span, 1.0))[:, None]
        xy = p0 + t * (p1 - p0)
        d = (1 - t) * self.tangent[i] + t * self.tangent[i + 1]
        return xy[:, 0], xy[:, 1], np.arctan2(d[:, 1], d[:, 0])


@dataclass
class Network:
    """Lanes and connectors of a city, indexed 0..M-1 in fid order."""

    fid: np.ndarray
    lines: Polylines
    is_connector: np.ndarray
    lane_index: np.ndarray
    roadblock: np.ndarray  # roadblock fid
    left: np.ndarray  # neighbour object index, -1 if none
    right: np.ndarray
    successors: list[np.ndarray]
    speed_limit: np.ndarray
    curve_speed: np.ndarray  # comfortable speed through the object (inf on lanes)
    control: np.ndarray  # lanes: control at their end; connectors: of their intersection
    stop_s: np.ndarray  # lanes: arc length of the stop line (inf if none)
    intersection: np.ndarray  # index into City.intersections order, -1 if none
    movement: np.ndarray
    width: np.ndarray
    yields_to: dict[int, np.ndarray]  # permissive turn -> oncoming connectors it gives way to

    @property
    def length(self) -> np.ndarray:
        return self.lines.length

    def index_of(self, fids: np.ndarray) -> np.ndarray:
        return np.searchsorted(self.fid, fids)


def build_network(city: City) -> Network:
    """Flatten the city's lanes and connectors into a Network."""
    objs = [city.lanes[f] for f in sorted(city.lanes)]
    fid = np.array([o.fid for o in objs], dtype=np.int64)
    inter_fids = sorted(city.intersections)
    inter_index = {f: i for i, f in enumerate(inter_fids)}

    def idx(f: int) -> int:
        return int(np.searchsorted(fid, f)) if f >= 0 else -1

    lines = Polylines.from_list([o.points for o in objs])
    curve_speed = np.full(len(objs), np.inf)
    for k, o in enumerate(objs):
        if o.is_connector and len(o.points) > 2:
            h = np.unwrap(pl.headings(o.points))
            ds = np.hypot(*np.diff(o.points, axis=0).T)
            kappa = np.abs(np.diff(h)) / np.maximum((ds[1:] + ds[:-1]) / 2, 1e-6)
            kmax = float(kappa.max()) if len(kappa) else 0.0
            if kmax > 1e-4:
                curve_speed[k] = np.sqrt(LATERAL_ACCEL_MPS2 / kmax)
    has_control = np.array([(not o.is_connector) and o.control != CONTROL_NONE for o in objs])
    return Network(
        fid=fid,
        lines=lines,
        is_connector=np.array([o.is_connector for o in objs]),
        lane_index=np.array([o.lane_index for o in objs]),
        roadblock=np.array([o.roadblock for o in objs], dtype=np.int64),
        left=np.array([idx(o.left) for o in objs]),
        right=np.array([idx(o.right) for o in objs]),
        successors=[np.array([idx(s) for s in o.successors], dtype=np.int64) for o in objs],
        speed_limit=np.array([o.speed_limit_mps for o in objs]),
        curve_speed=curve_speed,
        control=np.array([CONTROL_CODES[o.control] for o in objs]),
        stop_s=np.where(has_control, lines.length - STOP_LINE_SETBACK_M, np.inf),
        intersection=np.array([inter_index.get(o.intersection, -1) for o in objs]),
        movement=np.array([MOVEMENT_CODES[o.movement] for o in objs]),
        width=np.array([o.width_m for o in objs]),
        yields_to={idx(c): np.array([idx(x) for x in oncoming], dtype=np.int64)
                   for inter in city.intersections.values() for c, oncoming in inter.permissive.items()},
    )
