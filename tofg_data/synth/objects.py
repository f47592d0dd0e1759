"""Everything on the map besides moving traffic: pedestrians, parked cars, static objects."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.synth.city import City
from tofg_data.synth.network import Polylines

PED_CATEGORY, PARKED_CATEGORY = "pedestrian", "vehicle"


@dataclass(frozen=True)
class ObjectsConfig:
    pedestrians_per_km: float = 20.0  # of sidewalk
    standing_fraction: float = 0.15
    parked_fill: float = 0.6  # share of car-park slots taken
    work_zones: int = 6  # groups of cones / barriers / signs on sidewalks
    generic_per_km: float = 4.0


@dataclass
class Pedestrians:
    """Walkers going back and forth along the sidewalks."""

    lines: Polylines
    line: np.ndarray
    s: np.ndarray
    speed: np.ndarray  # signed: negative walks against the sidewalk's direction
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray

    def step(self, dt_s: float) -> None:
        self.s = self.s + self.speed * dt_s
        end = self.lines.length[self.line]
        turn = (self.s < 0) | (self.s > end)
        self.speed[turn] *= -1.0
        self.s = np.clip(self.s, 0.0, end)

    def poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """x, y, heading and global velocity (vx, vy) of every pedestrian."""
        x, y, h = self.lines.locate(self.line, self.s)
        h = wrap_angle(np.where(self.speed < 0, h + np.pi, h))
        speed = np.abs(self.speed)
        return x, y, h, speed * np.cos(h), speed * np.sin(h)


@dataclass
class StaticObjects:
    """Objects that never move (parked cars included): fixed boxes."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    category: np.ndarray  # category names


def spawn_pedestrians(city: City, config: ObjectsConfig, rng: np.random.Generator) -> Pedestrians:
    fids = sorted(city.walkways)
    lines = Polylines.from_list([city.walkways[f] for f in fids])
    counts = rng.poisson(config.pedestrians_per_km * lines.length / 1000.0)
    line = np.repeat(np.arange(len(fids)), counts)
    n = len(line)
    s = rng.uniform(0.0, 1.0, n) * lines.length[line]
    speed = rng.uniform(1.0, 1.6, n) * rng.choice([-1.0, 1.0], n)
    speed[rng.random(n) < config.standing_fraction] = 0.0
    return Pedestrians(lines, line, s, speed, rng.uniform(0.5, 0.8, n), rng.uniform(0.5, 0.8, n),
                       rng.uniform(1.5, 1.9, n))


def place_static_objects(city: City, config: ObjectsConfig, rng: np.random.Generator) -> StaticObjects:
    """Parked cars in car parks, work zones and street furniture on sidewalks."""
    xs, ys, yaws, ls, ws, hs, cats = [], [], [], [], [], [], []

    def add(x, y, yaw, length, width, height, cat):
        xs.append(x), ys.append(y), yaws.append(yaw), ls.append(length), ws.append(width), hs.append(height)
        cats.append(cat)

    for fid in sorted(city.carparks):
        poly, heading = city.carparks[fid]
        minx, miny, maxx, maxy = poly.bounds
        c, s = np.cos(heading), np.sin(heading)
        center = np.array(poly.centroid.coords[0])
        extent = max(maxx - minx, maxy - miny)
        for u in np.arange(-extent / 2 + 1.5, extent / 2 - 1.0, 2.7):
            for w in (-4.0, 4.0):
                p = center + u * np.array([c, s]) + w * np.array([-s, c])
                if rng.random() < config.parked_fill and poly.contains(shapely.Point(p)):
                    add(p[0], p[1], heading + np.pi / 2 + rng.normal(0, 0.03), rng.uniform(4.3, 5.2),
                        rng.uniform(1.8, 2.0), rng.uniform(1.45, 1.8), PARKED_CATEGORY)
    walk = sorted(city.walkways)
    lines = Polylines.from_list([city.walkways[f] for f in walk])
    for _ in range(config.work_zones):
        i = int(rng.integers(len(walk)))
        s0 = rng.uniform(0.0, max(lines.length[i] - 20.0, 1.0))
        pos = s0 + np.arange(int(rng.integers(4, 9))) * 2.0
        x, y, h = lines.locate(np.full(len(pos), i), pos)
        for k in range(len(pos)):
            kind = "barrier" if k % 3 == 2 else "traffic_cone"
            size = (1.5, 0.4, 1.0) if kind == "barrier" else (0.4, 0.4, 0.7)
            add(x[k], y[k], h[k], *size, kind)
        add(x[0] - 1.5 * np.cos(h[0]), y[0] - 1.5 * np.sin(h[0]), h[0], 0.6, 0.1, 1.6, "czone_sign")
    n_generic = rng.poisson(config.generic_per_km * lines.length.sum() / 1000.0)
    line = rng.integers(len(walk), size=n_generic)
    x, y, h = lines.locate(line, rng.uniform(0, 1, n_generic) * lines.length[line])
    for k in range(n_generic):
        add(x[k], y[k], h[k], rng.uniform(0.5, 1.0), rng.uniform(0.5, 1.0), rng.uniform(0.8, 1.2), "generic_object")
    return StaticObjects(*(np.array(v, dtype=float) for v in (xs, ys, yaws, ls, ws, hs)), np.array(cats))
