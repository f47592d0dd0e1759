"""Vehicle traffic on the city's lane graph: IDM car following, MOBIL lane changes, signals.

All vehicles (cars, trucks, cyclists and the ego) advance together each step with array
arithmetic. Leaders are found for every vehicle at once by one sorted array of "entries"
(vehicle positions per lane object) and ``searchsorted``; two kinds of extra entries make the
rule complete:

- a vehicle changing lanes also stands on the lane it leaves until the manoeuvre ends, so
  followers in both lanes see it (it is in two lanes for 3 to 5 s);
- a vehicle on a connector also stands, at a negative arc length, on the lane the connector
  leads into, so vehicles merging from different connectors queue by distance to the merge.

Decisions (lane changes, turns at the next intersection, all-way-stop turns) are per-vehicle
Python, but they happen a few times a second in total, not every step for every vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tofg_data.nuplan.vehicle import EGO_HEIGHT_M, EGO_LENGTH_M, EGO_WIDTH_M
from tofg_data.synth.network import CONTROL_CODES, MOVEMENT_CODES, Network
from tofg_data.synth.signals import GREEN, RED, YELLOW, SignalPlan

KEY_STRIDE = 100_000.0  # object index * stride + arc length: one sortable key per entry
MERGE_LOOKAHEAD_M = 40.0
LEADER_HORIZON_M = 200.0
LANE_CHANGE_COOLDOWN_S = 6.0
YELLOW_DECEL_MPS2 = 4.0  # a vehicle stops for yellow if it can at this deceleration
YIELD_DISTANCE_M = 35.0  # a turn across traffic waits for oncoming vehicles this close to the box
EGO_VOLUNTARY_LANE_CHANGE_S = 30.0  # mean time between unprompted ego lane changes
STOP_SIGN, SIGNAL = CONTROL_CODES["stop"], CONTROL_CODES["signal"]
CAR, BICYCLE = 0, 1
# how vehicles pick their movement at the next intersection
MOVEMENT_WEIGHTS = {MOVEMENT_CODES["straight"]: 0.6, MOVEMENT_CODES["left"]: 0.2, MOVEMENT_CODES["right"]: 0.2}
EGO_MOVEMENT_WEIGHTS = {MOVEMENT_CODES["straight"]: 0.4, MOVEMENT_CODES["left"]: 0.3, MOVEMENT_CODES["right"]: 0.3}


@dataclass(frozen=True)
class TrafficConfig:
    """Traffic behaviour; ``vehicles_per_km_lane`` is what the --density presets change."""

    dt_s: float = 0.05
    vehicles_per_km_lane: float = 20.0
    cyclist_fraction: float = 0.04
    truck_fraction: float = 0.08
    lane_change_s: tuple[float, float] = (3.0, 5.0)
    mobil_interval_s: float = 1.0
    safe_decel_mps2: float = 4.0
    min_spawn_gap_m: float = 12.0


@dataclass
class LaneChange:
    """One completed or ongoing lane change (times in simulation seconds)."""

    vehicle: int
    from_object: int
    to_object: int
    direction: str  # "left" or "right"
    start_s: float
    duration_s: float

    @property
    def crossing_s(self) -> float:
        return self.start_s + self.duration_s / 2  # the symmetric lateral profile crosses at half

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


def _quintic(u: np.ndarray) -> np.ndarray:
    return u**3 * (10 - 15 * u + 6 * u**2)


def _quintic_rate(u: np.ndarray) -> np.ndarray:
    return 30 * u**2 * (1 - u) ** 2


@dataclass
class TrafficSim:
    net: Network
    signals: SignalPlan
    config: TrafficConfig
    rng: np.random.Generator
    t_s: float = 0.0
    lane_changes: list[LaneChange] = field(default_factory=list)

    def __post_init__(self) -> None:
        net = self.net
        self._cum = [net.lines._key[a:b] - net.lines._base[i]
                     for i, (a, b) in enumerate(zip(net.lines.start, net.lines.end))]
        self._conn_entry = np.array([s[0] if c and len(s) else -1 for c, s in zip(net.is_connector, net.successors)])
        # per roadblock: every connector leaving it, to find lanes that reach a chosen exit
        rb_of = {}
        for i in np.flatnonzero(~net.is_connector):
            rb_of.setdefault(int(net.roadblock[i]), []).append(int(i))
        self._roadblock_lanes = rb_of
        self._exit_rb = np.array([net.roadblock[self._conn_entry[i]] if net.is_connector[i] else -1
                                  for i in range(len(net.fid))])
        # the lane each connector leaves (its only predecessor)
        self._conn_origin = np.full(len(net.fid), -1, dtype=np.int64)
        for i in np.flatnonzero(~net.is_connector):
            self._conn_origin[net.successors[i]] = i
        # permissive turns: the oncoming connectors to give way to (their approach lanes follow)
        self._yield_conflicts = {c: np.unique(o) for c, o in net.yields_to.items() if len(o)}
        self._spawn()

    # ---------------------------------------------------------------- set up
    def _spawn(self) -> None:
        net, cfg, rng = self.net, self.config, self.rng
        objs, ss = [], []
        for i in np.flatnonzero(~net.is_connector):
            length = net.length[i]
            n = rng.poisson(cfg.vehicles_per_km_lane * length / 1000.0)
            s = np.sort(rng.uniform(8.0, max(length - 15.0, 9.0), n))
            keep = np.concatenate([[True], np.diff(s) > cfg.min_spawn_gap_m]) if n else np.zeros(0, bool)
            objs += [i] * int(keep.sum())
            ss += list(s[keep])
        order = rng.permutation(len(objs))
        obj = np.array(objs, dtype=np.int64)[order]
        s = np.array(ss)[order]
        # the ego: first vehicle on a long lane of a multi-lane road, so it has room to change lanes
        multi = np.array([net.left[o] >= 0 or net.right[o] >= 0 for o in obj]) & (net.length[obj] > 120)
        ego = int(np.flatnonzero(multi)[0]) if multi.any() else 0
        obj[[0, ego]], s[[0, ego]] = obj[[ego, 0]], s[[ego, 0]]
        n = len(obj)
        self.n = n
        self.obj, self.s = obj, s
        self.category = np.full(n, CAR)
        curb = np.array([net.right[o] < 0 for o in obj])
        bikes = (rng.random(n) < cfg.cyclist_fraction * 3) & curb
        bikes[0] = False
        self.category[bikes] = BICYCLE
        trucks = (rng.random(n) < cfg.truck_fraction) & ~bikes
        trucks[0] = False
        self.length = np.clip(rng.normal(4.7, 0.35, n), 3.9, 5.6)
        self.width = np.clip(rng.normal(1.95, 0.08, n), 1.7, 2.2)
        self.height = np.clip(rng.normal(1.6, 0.15, n), 1.35, 2.0)
        self.length[trucks] = rng.uniform(8.0, 12.5, trucks.sum())
        self.width[trucks] = rng.uniform(2.4, 2.6, trucks.sum())
        self.height[trucks] = rng.uniform(3.0, 3.6, trucks.sum())
        self.length[bikes], self.width[bikes], self.height[bikes] = 1.8, 0.65, 1.7
        self.length[0], self.width[0], self.height[0] = EGO_LENGTH_M, EGO_WIDTH_M, EGO_HEIGHT_M
        self.speed_factor = rng.uniform(0.9, 1.15, n)
        self.bike_speed = rng.uniform(4.5, 6.5, n)
        self.T = rng.uniform(1.0, 1.8, n)
        self.amax = np.where(trucks, 0.8, rng.uniform(1.2, 2.0, n))
        self.b = rng.uniform(1.6, 2.6, n)
        self.s0 = np.full(n, 2.0)
        self.politeness = rng.uniform(0.2, 0.5, n)
        self.threshold = rng.uniform(0.15, 0.4, n)
        self.politeness[0], self.threshold[0] = 0.1, 0.05  # an eager ego: lane changes to mine
        self.v = self._desired_speed() * 0.5
        self.a = np.zeros(n)
        self.plan = np.full((n, 3), -1, dtype=np.int64)
        self.targets: list[dict[int, int]] = [dict() for _ in range(n)]  # lane -> exit roadblock
        self.lc_active = np.zeros(n, bool)
        self.lc_from = np.full(n, -1, dtype=np.int64)
        self.lc_t = np.zeros(n)
        self.lc_dur = np.ones(n)
        self.lc_left = np.zeros(n, bool)
        self.last_lc_end = np.full(n, -np.inf)
        self.sign_state = np.zeros(n, dtype=np.int8)  # 0 approaching, 1 waiting, 2 granted
        self.sign_since = np.zeros(n)
        self.ego_next_voluntary = float(rng.exponential(EGO_VOLUNTARY_LANE_CHANGE_S))
        self.next_mobil = rng.uniform(0, self.config.mobil_interval_s, n)
        self.leader = np.full(n, -1, dtype=np.int64)
        self.gap = np.full(n, np.inf)
        for k in range(n):
            self._replan(k)

    # ---------------------------------------------------------------- planning
    def _choose_exit(self, k: int, lane: int) -> int:
        """Pick the exit roadblock of the intersection after ``lane`` (by movement weights)."""
        lanes = self._roadblock_lanes[int(self.net.roadblock[lane])]
        if self.category[k] == BICYCLE:
            lanes = [lane]  # cyclists keep to their lane and take what it offers
        options: dict[int, int] = {}
        for ln in lanes:
            for c in self.net.successors[ln]:
                options.setdefault(int(self._exit_rb[c]), int(self.net.movement[c]))
        exits = sorted(options)
        weights = EGO_MOVEMENT_WEIGHTS if k == 0 else MOVEMENT_WEIGHTS
        w = np.array([weights.get(options[e], 0.2) for e in exits])
        return exits[int(self.rng.choice(len(exits), p=w / w.sum()))]

    def _connector_towards(self, k: int, lane: int) -> int:
        """The connector from ``lane`` towards the vehicle's chosen exit, else any connector."""
        if lane not in self.targets[k]:
            self.targets[k][lane] = self._choose_exit(k, lane)
        target = self.targets[k][lane]
        succ = self.net.successors[lane]
        good = [int(c) for c in succ if self._exit_rb[c] == target]
        if good:
            return good[0]
        return int(succ[self.rng.integers(len(succ))]) if len(succ) else -1

    def _next_after(self, k: int, o: int) -> int:
        if o < 0:
            return -1
        if self.net.is_connector[o]:
            return int(self._conn_entry[o])
        return self._connector_towards(k, o)

    def _replan(self, k: int) -> None:
        """Plan the next three objects after the vehicle's current one."""
        o = int(self.obj[k])
        for d in range(3):
            o = self._next_after(k, o)
            self.plan[k, d] = o
        self._forget_passed_targets(k)

    def _forget_passed_targets(self, k: int) -> None:
        keep = {int(self.obj[k])} | {int(p) for p in self.plan[k]}
        self.targets[k] = {ln: t for ln, t in self.targets[k].items() if ln in keep}

    def _desired_lanes(self, k: int, lane: int) -> list[int]:
        target = self.targets[k].get(lane)
        lanes = self._roadblock_lanes[int(self.net.roadblock[lane])]
        return [ln for ln in lanes if any(self._exit_rb[c] == target for c in self.net.successors[ln])]

    # ---------------------------------------------------------------- the step
    def _desired_speed(self) -> np.ndarray:
        limit = self.net.speed_limit[self.obj]
        return np.where(self.category == BICYCLE, np.minimum(self.bike_speed, limit),
                        np.minimum(limit * self.speed_factor, self.net.curve_speed[self.obj]))

    def _from_s(self) -> np.ndarray:
        """Arc length on the lane being left, for vehicles changing lanes (NaN otherwise)."""
        out = np.full(self.n, np.nan)
        for k in np.flatnonzero(self.lc_active):
            out[k] = np.interp(self.s[k], self._cum[self.obj[k]], self._cum[self.lc_from[k]])
        return out

    def _build_entries(self, from_s: np.ndarray) -> None:
        net = self.net
        veh = np.arange(self.n)
        lc = self.lc_active
        on_conn = net.is_connector[self.obj]
        remaining = net.length[self.obj] - self.s
        merging = on_conn & (remaining < MERGE_LOOKAHEAD_M)
        e_obj = np.concatenate([self.obj, self.lc_from[lc], self._conn_entry[self.obj[merging]]])
        e_s = np.concatenate([self.s, from_s[lc], -remaining[merging]])
        e_veh = np.concatenate([veh, veh[lc], veh[merging]])
        key = e_obj * KEY_STRIDE + e_s
        order = np.argsort(key, kind="stable")
        self._keys, self._e_obj, self._e_s, self._e_veh = key[order], e_obj[order], e_s[order], e_veh[order]

    def _leaders(self, q_obj: np.ndarray, q_s: np.ndarray, plan: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Centre distance to, and index of, the first vehicle ahead along each query's path."""
        nq = len(q_obj)
        dist = np.full(nq, np.inf)
        lead = np.full(nq, -1, dtype=np.int64)
        open_ = q_obj >= 0
        q_obj, q_s = q_obj.copy(), q_s.copy()
        depth = 0 if plan is None else plan.shape[1]
        n_e = len(self._keys)
        for d in range(depth + 1):
            k = np.searchsorted(self._keys, q_obj * KEY_STRIDE + q_s + 1e-3)
            kk = np.minimum(k, n_e - 1)
            hit = open_ & (k < n_e) & (self._e_obj[kk] == q_obj)
            dist[hit] = self._e_s[kk[hit]] - q_s[hit]
            lead[hit] = self._e_veh[kk[hit]]
            open_ &= ~hit
            if d == depth:
                break
            q_s = q_s - self.net.length[np.maximum(q_obj, 0)]
            q_obj = plan[:, d]
            open_ &= (q_obj >= 0) & (-q_s < LEADER_HORIZON_M)
        lead[dist > LEADER_HORIZON_M] = -1
        return np.where(lead >= 0, dist, np.inf), lead

    def _idm(self, idx: np.ndarray, v: np.ndarray, v0: np.ndarray, gap: np.ndarray, dv: np.ndarray) -> np.ndarray:
        s_star = self.s0[idx] + np.maximum(0.0, v * self.T[idx] + v * dv / (2 * np.sqrt(self.amax[idx] * self.b[idx])))
        free = 1 - (v / np.maximum(v0, 0.1)) ** 4
        inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
        return self.amax[idx] * (free - inter)

    def step(self) -> None:
        """Advance every vehicle by one time step."""
        net, cfg, dt = self.net, self.config, self.config.dt_s
        n = self.n
        idx = np.arange(n)
        from_s = self._from_s()
        self._build_entries(from_s)
        dist, lead = self._leaders(self.obj, self.s, self.plan)
        lc = np.flatnonzero(self.lc_active)
        if len(lc):  # a lane changer also keeps its distance in the lane it leaves
            d2, l2 = self._leaders(self.lc_from[lc], from_s[lc], None)
            closer = d2 < dist[lc]
            dist[lc[closer]], lead[lc[closer]] = d2[closer], l2[closer]
        v_lead = np.where(lead >= 0, self.v[np.maximum(lead, 0)], 0.0)
        gap = dist - (self.length + np.where(lead >= 0, self.length[np.maximum(lead, 0)], 0.0)) / 2
        self.leader, self.gap = lead, gap
        self._v0 = self._desired_speed()
        self._a_follow = self._idm(idx, self.v, self._v0, gap, self.v - v_lead)

        # virtual stopped obstacles at stop lines
        status = self.signals.status(self.t_s)
        nxt = self.plan[:, 0]
        front = self.s + self.length / 2
        stop_s = net.stop_s[self.obj]
        before_line = (front < stop_s + 0.5) & ~net.is_connector[self.obj]
        to_line = stop_s - front
        nxt_status = np.where(nxt >= 0, status[np.maximum(nxt, 0)], 3)
        can_stop = to_line > self.v**2 / (2 * YELLOW_DECEL_MPS2) + 0.5 * self.v  # else it goes through
        must_stop = (nxt_status == RED) | ((nxt_status == YELLOW) & can_stop)
        control = net.control[self.obj]
        must_stop |= (control == STOP_SIGN) & (self.sign_state != 2)
        # do not enter the box unless the exit lane has room
        entry = np.where(nxt >= 0, self._conn_entry[np.maximum(nxt, 0)], -1)
        room_d, room_l = self._leaders(entry, np.full(n, -1e-3), None)
        room = room_d - np.where(room_l >= 0, self.length[np.maximum(room_l, 0)] / 2, 0.0)
        queue_slow = (room_l >= 0) & (self.v[np.maximum(room_l, 0)] < 2.0)
        jammed = (room < self.length + 3.0) & queue_slow
        must_stop |= jammed & (control != 0)
        must_stop |= self._must_yield(nxt, status, before_line & (to_line < YIELD_DISTANCE_M))
        # the stop line acts as a stopped leader where it is nearer than the real one
        at_line = before_line & must_stop & np.isfinite(stop_s) & (to_line < gap)
        gap = np.where(at_line, to_line, gap)
        v_lead = np.where(at_line, 0.0, v_lead)

        a = self._idm(idx, self.v, self._v0, gap, self.v - v_lead)
        # slow down ahead of a tight connector
        ahead = np.maximum(nxt, 0)
        vc = np.where(nxt >= 0, net.curve_speed[ahead], np.inf)
        d_c = np.maximum(net.length[self.obj] - self.s - 2.0, 1.0)
        a = np.where(self.v > vc, np.minimum(a, (vc**2 - self.v**2) / (2 * d_c)), a)
        a = np.clip(a, -8.0, self.amax)
        v_new = np.maximum(self.v + a * dt, 0.0)
        self.s = self.s + (self.v + v_new) / 2 * dt
        self.a = (v_new - self.v) / dt
        self.v = v_new
        self.t_s += dt

        self._stop_signs(to_line, control)
        self._advance_lane_changes()
        for k in np.flatnonzero(self.s > net.length[self.obj]):
            self._transition(int(k))
        due = np.flatnonzero(self.next_mobil <= self.t_s)
        if len(due):
            self.next_mobil[due] += cfg.mobil_interval_s
            self._build_entries(self._from_s())
            for k in due:
                self._consider_lane_change(int(k))

    def _must_yield(self, nxt: np.ndarray, status: np.ndarray, near_line: np.ndarray) -> np.ndarray:
        """Permissive turns across traffic wait while oncoming traffic is in or near the box."""
        out = np.zeros(self.n, bool)
        turning = near_line & (nxt >= 0) & (status[np.maximum(nxt, 0)] == GREEN)
        candidates = np.flatnonzero(turning)
        if not len(candidates):
            return out
        for c in np.unique(nxt[candidates]):
            oncoming = self._yield_conflicts.get(int(c))
            if oncoming is None:
                continue
            live = oncoming[status[oncoming] != RED]
            if not len(live):
                continue  # protected phase: oncoming traffic has red
            lanes = self._conn_origin[live]
            lo = np.concatenate([live * KEY_STRIDE, lanes * KEY_STRIDE + self.net.length[lanes] - YIELD_DISTANCE_M])
            hi = np.concatenate([live, lanes]) * KEY_STRIDE + KEY_STRIDE - 1
            if (np.searchsorted(self._keys, hi) > np.searchsorted(self._keys, lo)).any():
                out[candidates[nxt[candidates] == c]] = True
        return out

    def _stop_signs(self, to_line: np.ndarray, control: np.ndarray) -> None:
        """All-way stops: stop, then go first-come first-served when the box is clear."""
        net = self.net
        waiting = (control == STOP_SIGN) & (self.sign_state == 0) & (self.v < 0.3) & (to_line < self.s0 + 1.5)
        self.sign_state[waiting] = 1
        self.sign_since[waiting] = self.t_s
        queue = np.flatnonzero(self.sign_state == 1)
        if not len(queue):
            return
        on_conn = net.is_connector[self.obj]
        inside_inter = net.intersection[self.obj[on_conn]]
        inside_from = net.roadblock[self._conn_origin[self.obj[on_conn]]]
        for k in queue[np.argsort(self.sign_since[queue], kind="stable")]:
            inter = net.intersection[self.obj[k]]
            here = inside_inter == inter
            approach = net.roadblock[self.obj[k]]
            if not here.any() or (inside_from[here] == approach).all():
                self.sign_state[k] = 2
                inside_inter = np.append(inside_inter, inter)
                inside_from = np.append(inside_from, approach)


    def _advance_lane_changes(self) -> None:
        k = np.flatnonzero(self.lc_active)
        self.lc_t[k] += self.config.dt_s
        done = k[self.lc_t[k] >= self.lc_dur[k]]
        self.lc_active[done] = False
        self.lc_from[done] = -1
        self.last_lc_end[done] = self.t_s

    def _transition(self, k: int) -> None:
        net = self.net
        while self.s[k] > net.length[self.obj[k]]:
            nxt = int(self.plan[k, 0])
            if nxt < 0:  # dead end: stay at the end of the lane
                self.s[k], self.v[k] = net.length[self.obj[k]], 0.0
                return
            if self.lc_active[k]:  # finish a manoeuvre cut short by the lane's end
                self.lc_active[k], self.lc_from[k] = False, -1
            self.s[k] -= net.length[self.obj[k]]
            self.obj[k] = nxt
            self.sign_state[k] = 0
            self.plan[k, :-1] = self.plan[k, 1:]
            self.plan[k, -1] = self._next_after(k, int(self.plan[k, -2]))
            self._forget_passed_targets(k)

    # ---------------------------------------------------------------- lane changes
    def _around(self, lane: int, s: float) -> tuple[int, float, int, float]:
        """(leader, its distance, follower, its distance) around arc length ``s`` of ``lane``."""
        i = int(np.searchsorted(self._keys, lane * KEY_STRIDE + s))
        lead, d_lead, foll, d_foll = -1, np.inf, -1, np.inf
        if i < len(self._keys) and self._e_obj[i] == lane:
            lead, d_lead = int(self._e_veh[i]), float(self._e_s[i] - s)
        if i > 0 and self._e_obj[i - 1] == lane:
            foll, d_foll = int(self._e_veh[i - 1]), float(s - self._e_s[i - 1])
        return lead, d_lead, foll, d_foll

    def _consider_lane_change(self, k: int) -> None:
        net = self.net
        lane = int(self.obj[k])
        if net.is_connector[lane] or self.lc_active[k] or self.category[k] == BICYCLE:
            return
        if self.t_s - self.last_lc_end[k] < LANE_CHANGE_COOLDOWN_S:
            return
        remaining = net.length[lane] - self.s[k]
        duration = float(self.rng.uniform(*self.config.lane_change_s))
        need = self.v[k] * duration + 15.0
        if remaining < need:
            return
        desired = self._desired_lanes(k, lane)
        if self.v[k] < 3.0 and (not desired or lane in desired):
            return  # no weaving through stopped queues unless the route needs it
        idx1 = np.array([k])
        v0 = self._v0[k]
        best, best_gain = -1, 0.0
        safe = []  # safe targets that keep the vehicle on its route
        for target in (int(net.left[lane]), int(net.right[lane])):
            if target < 0:
                continue
            s2 = float(np.interp(self.s[k], self._cum[lane], self._cum[target]))
            if net.length[target] - s2 < need:
                continue
            lead, d_lead, foll, d_foll = self._around(target, s2)
            gap_lead = d_lead - (self.length[k] + (self.length[lead] if lead >= 0 else 0.0)) / 2
            if gap_lead < 2.0:
                continue
            a_new = self._idm(idx1, self.v[k:k + 1], np.array([v0]), np.array([gap_lead]),
                              np.array([self.v[k] - (self.v[lead] if lead >= 0 else 0.0)]))[0]
            polite = 0.0
            if foll >= 0:
                gap_f = d_foll - (self.length[k] + self.length[foll]) / 2
                if gap_f < 2.0:
                    continue
                a_f = self._idm(np.array([foll]), self.v[foll:foll + 1], self._v0[foll:foll + 1],
                                np.array([gap_f]), np.array([self.v[foll] - self.v[k]]))[0]
                if a_f < -self.config.safe_decel_mps2:
                    continue
                polite = self.politeness[k] * (a_f - self._a_follow[foll])
            gain = a_new - self._a_follow[k] + polite - self.threshold[k]
            if desired:
                here = lane in desired
                there = target in desired
                if here and not there:
                    gain -= 1.0 if remaining < 150.0 else 0.3
                elif not here:
                    closer = min(abs(net.lane_index[target] - net.lane_index[d]) for d in desired) < \
                        min(abs(net.lane_index[lane] - net.lane_index[d]) for d in desired)
                    gain += (1.0 + 2.0 * max(0.0, 1.0 - remaining / 300.0)) * (1 if closer else -1)
            if not desired or target in desired or lane not in desired:
                safe.append(target)
            if gain > best_gain:
                best, best_gain = target, gain
        if best < 0 and k == 0 and safe and self.t_s >= self.ego_next_voluntary:
            # the ego also changes lanes unprompted now and then (positioning, as drivers do),
            # so lane-change mining has material; each change still passes the safety checks
            best = safe[int(self.rng.integers(len(safe)))]
        if best < 0:
            return
        if k == 0:
            self.ego_next_voluntary = self.t_s + float(self.rng.exponential(EGO_VOLUNTARY_LANE_CHANGE_S))
        s2 = float(np.interp(self.s[k], self._cum[lane], self._cum[best]))
        self.lc_active[k], self.lc_from[k], self.lc_t[k], self.lc_dur[k] = True, lane, 0.0, duration
        self.lc_left[k] = best == net.left[lane]
        self.lane_changes.append(LaneChange(k, lane, best, "left" if self.lc_left[k] else "right",
                                            self.t_s, duration))
        if lane in self.targets[k]:
            self.targets[k][best] = self.targets[k][lane]
        self.obj[k], self.s[k] = best, s2
        self._replan(k)

    # ---------------------------------------------------------------- observation
    def poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Box centre (x, y) and heading of every vehicle, lane changes blended laterally."""
        x, y, h = self.net.lines.locate(self.obj, self.s)
        k = np.flatnonzero(self.lc_active)
        if len(k):
            fs = np.array([np.interp(self.s[i], self._cum[self.obj[i]], self._cum[self.lc_from[i]]) for i in k])
            fx, fy, fh = self.net.lines.locate(self.lc_from[k], fs)
            u = np.clip(self.lc_t[k] / self.lc_dur[k], 0.0, 1.0)
            f = _quintic(u)
            x[k] = (1 - f) * fx + f * x[k]
            y[k] = (1 - f) * fy + f * y[k]
            sep = (self.net.width[self.obj[k]] + self.net.width[self.lc_from[k]]) / 2
            lateral = _quintic_rate(u) / self.lc_dur[k] * sep * np.where(self.lc_left[k], 1.0, -1.0)
            h[k] = h[k] + np.arctan2(lateral, np.maximum(self.v[k], 1.0))
        return x, y, h

    def lateral_progress(self) -> np.ndarray:
        """Fraction of the lateral move done (0 before, 1 after), NaN when not changing lanes."""
        out = np.full(self.n, np.nan)
        k = np.flatnonzero(self.lc_active)
        out[k] = _quintic(np.clip(self.lc_t[k] / self.lc_dur[k], 0.0, 1.0))
        return out
