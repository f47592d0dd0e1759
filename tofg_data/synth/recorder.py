"""Run one log's simulation and keep what a nuPlan car would have recorded.

Per lidar frame (20 Hz) the recorder keeps every object within perception range of the ego, the
ego's own state (one extra frame at the end, so ~100 Hz poses can be interpolated up to the last
frame), the lights of the intersection ahead, and the true lane of every vehicle. Turning that
into nuPlan's tables is ``log_tables.py``'s job.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tofg_data.nuplan.locations import Location
from tofg_data.synth.city import City
from tofg_data.synth.network import Network
from tofg_data.synth.objects import (
    ObjectsConfig,
    Pedestrians,
    StaticObjects,
    place_static_objects,
    spawn_pedestrians,
)
from tofg_data.synth.signals import NO_SIGNAL, RED, SignalPlan
from tofg_data.synth.tags import NEAR_RADIUS_M
from tofg_data.synth.traffic import LaneChange, TrafficConfig, TrafficSim

# actor ids: simulated vehicles keep their index (the ego is 0), then pedestrians, then statics
PED_BASE, STATIC_BASE = 1_000_000, 2_000_000
PROGRESS_FRAMES = 200  # 10 s of log
LIGHTS_RANGE_M = 60.0  # statuses are recorded for intersections whose centre is this close
BOX_FIELDS = ("frame", "actor", "x", "y", "yaw", "vx", "vy", "lane", "other_lane")


@dataclass(frozen=True)
class LogSpec:
    """Everything that determines one synthetic log."""

    log_name: str
    vehicle_name: str
    location: Location
    duration_s: float
    start_timestamp_us: int
    seed: int
    traffic: TrafficConfig = TrafficConfig()
    objects: ObjectsConfig = ObjectsConfig()
    noise: bool = True
    perception_range_m: float = 100.0
    warmup_s: float = 30.0
    track_break_per_s: float = 0.01  # with noise: chance per second that the tracker loses a track


@dataclass
class Recording:
    """A simulated log in local metres; per-frame arrays are aligned on ``frame``."""

    n_frames: int
    dt_s: float
    t_record_s: float  # simulation time of frame 0
    # boxes: one row per (frame, visible actor)
    frame: np.ndarray
    actor: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    lane: np.ndarray  # true lane / connector fid of vehicles, -1 for others
    other_lane: np.ndarray  # the second lane while a box straddles two, else -1
    # actors
    sim: TrafficSim
    pedestrians: Pedestrians
    static: StaticObjects
    # ego, frames 0..n_frames (one more than lidar frames)
    ego: dict[str, np.ndarray]
    # lights seen: (frame, connector fid, status code)
    lights: tuple[np.ndarray, np.ndarray, np.ndarray]

    @property
    def lane_changes(self) -> list[LaneChange]:
        return self.sim.lane_changes

    def reordered(self, order: np.ndarray) -> Recording:
        """The same recording with its box rows in ``order``."""
        rows = {name: getattr(self, name)[order] for name in BOX_FIELDS}
        return dataclasses.replace(self, **rows)

    def row_of(self, actor: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """Box row of each (actor, frame), -1 where that actor was not in range then."""
        key = self.actor * (self.n_frames + 1) + self.frame
        order = np.argsort(key)
        q = np.asarray(actor) * (self.n_frames + 1) + np.asarray(frame)
        if not len(order):
            return np.full(q.shape, -1, dtype=np.int64)
        pos = np.minimum(np.searchsorted(key[order], q), len(order) - 1)
        return np.where((key[order][pos] == q) & (np.asarray(actor) >= 0), order[pos], -1)


@dataclass
class _Columns:
    parts: dict[str, list[np.ndarray]] = field(default_factory=dict)

    def add(self, **arrays: np.ndarray) -> None:
        for k, v in arrays.items():
            self.parts.setdefault(k, []).append(v)

    def get(self, name: str, dtype=float) -> np.ndarray:
        p = self.parts.get(name)
        return np.concatenate(p) if p else np.zeros(0, dtype=dtype)


def _true_lanes(sim: TrafficSim, idx: np.ndarray, progress: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lane, other lane) fids of vehicles ``idx``: the centre's lane, and the second lane while
    the box straddles the boundary during a lane change (-1 otherwise)."""
    net = sim.net
    lc = sim.lc_active[idx]
    here = net.fid[sim.obj[idx]]
    left_from = net.fid[np.maximum(sim.lc_from[idx], 0)]
    p = progress[idx]
    before = lc & (p < 0.5)  # the lateral profile crosses the boundary at half way
    lane = np.where(before, left_from, here)
    sep = (net.width[sim.obj[idx]] + net.width[np.maximum(sim.lc_from[idx], 0)]) / 2
    two = lc & (np.abs(p - 0.5) * sep < sim.width[idx] / 2)
    other = np.where(two, np.where(before, here, left_from), -1)
    return lane, other


def simulate_log(spec: LogSpec, city: City, net: Network, signals: SignalPlan,
                 on_frames: Callable[[int, int], None] = lambda done, total: None) -> Recording:
    """Warm the traffic up, then record ``spec.duration_s`` of it around the ego;
    ``on_frames(done, total)`` hears of every PROGRESS_FRAMES recorded frames."""
    rng = np.random.default_rng(spec.seed)
    sim = TrafficSim(net, signals, spec.traffic, rng)
    peds = spawn_pedestrians(city, spec.objects, rng)
    static = place_static_objects(city, spec.objects, rng)
    dt = spec.traffic.dt_s
    for _ in range(int(round(spec.warmup_s / dt))):
        sim.step()
        peds.step(dt)
    t_record = sim.t_s
    n = int(round(spec.duration_s / dt))
    r2 = spec.perception_range_m**2
    near2 = NEAR_RADIUS_M**2
    boxes, ego, lights = _Columns(), _Columns(), _Columns()
    centres = [inter.polygon.centroid for _, inter in sorted(city.intersections.items())]
    inter_x = np.array([c.x for c in centres])
    inter_y = np.array([c.y for c in centres])
    signalised = net.is_connector & (signals.status(0.0) != NO_SIGNAL) & (net.intersection >= 0)
    for k in range(n + 1):
        if k % PROGRESS_FRAMES == 0:
            on_frames(k, n)
        x, y, h = sim.poses()
        progress = sim.lateral_progress()
        status = signals.status(sim.t_s)
        ex, ey = x[0], y[0]
        px, py, ph, pvx, pvy = peds.poses()
        d2 = (x - ex) ** 2 + (y - ey) ** 2
        pd2 = (px - ex) ** 2 + (py - ey) ** 2
        e_lane, e_other = _true_lanes(sim, np.array([0]), progress)
        nxt = sim.plan[0, 0]
        lead = sim.leader[0]
        ego.add(
            x=np.array([ex]), y=np.array([ey]), yaw=h[:1], v=sim.v[:1].copy(), a=sim.a[:1].copy(),
            obj=sim.obj[:1].copy(), lane=e_lane, other_lane=e_other, leader=np.array([lead]),
            gap=sim.gap[:1].copy(), lc_left=sim.lc_left[:1].copy(),
            leader_length=np.array([sim.length[lead] if lead >= 0 else 0.0]),
            leader_is_bike=np.array([lead >= 0 and sim.category[lead] == 1]),
            to_stop_line=np.array([net.stop_s[sim.obj[0]] - sim.s[0] - sim.length[0] / 2]),
            next_red=np.array([nxt >= 0 and status[nxt] == RED]),
            vehicles_near=np.array([np.count_nonzero(d2[1:] < near2)]),
            pedestrians_near=np.array([np.count_nonzero(pd2 < near2)]),
        )
        if k == n:
            break
        idx = np.flatnonzero(d2 < r2)
        idx = idx[idx != 0]  # the ego is not a box
        pv = np.flatnonzero(pd2 < r2)
        sv = np.flatnonzero((static.x - ex) ** 2 + (static.y - ey) ** 2 < r2)
        lane, other = _true_lanes(sim, idx, progress)
        none = np.full(len(pv) + len(sv), -1)
        boxes.add(
            frame=np.full(len(idx) + len(pv) + len(sv), k),
            actor=np.concatenate([idx, PED_BASE + pv, STATIC_BASE + sv]),
            x=np.concatenate([x[idx], px[pv], static.x[sv]]),
            y=np.concatenate([y[idx], py[pv], static.y[sv]]),
            yaw=np.concatenate([h[idx], ph[pv], static.yaw[sv]]),
            vx=np.concatenate([sim.v[idx] * np.cos(h[idx]), pvx[pv], np.zeros(len(sv))]),
            vy=np.concatenate([sim.v[idx] * np.sin(h[idx]), pvy[pv], np.zeros(len(sv))]),
            lane=np.concatenate([lane, none]), other_lane=np.concatenate([other, none]),
        )
        # lights of the intersections near the ego and of the one it is heading into
        near = (inter_x - ex) ** 2 + (inter_y - ey) ** 2 < LIGHTS_RANGE_M**2
        ahead = net.intersection[sim.obj[0]]
        if ahead >= 0:
            near[ahead] = True
        cons = np.flatnonzero(signalised & near[np.maximum(net.intersection, 0)])
        if len(cons):
            lights.add(frame=np.full(len(cons), k), connector=net.fid[cons], status=status[cons])
        sim.step()
        peds.step(dt)
    return Recording(
        n_frames=n, dt_s=dt, t_record_s=t_record,
        frame=boxes.get("frame", int).astype(np.int64), actor=boxes.get("actor", int).astype(np.int64),
        x=boxes.get("x"), y=boxes.get("y"), yaw=boxes.get("yaw"), vx=boxes.get("vx"), vy=boxes.get("vy"),
        lane=boxes.get("lane", int).astype(np.int64), other_lane=boxes.get("other_lane", int).astype(np.int64),
        sim=sim, pedestrians=peds, static=static,
        ego={k: np.concatenate(v) for k, v in ego.parts.items()},
        lights=(lights.get("frame", int).astype(np.int64), lights.get("connector", int).astype(np.int64),
                lights.get("status", int).astype(np.int64)),
    )
