"""Behaviour of the traffic: signal plans never green crossing movements, vehicles obey them."""

from __future__ import annotations

import numpy as np
import pytest

from tofg_data.nuplan.locations import location
from tofg_data.synth.city import CityConfig, build_city
from tofg_data.synth.network import build_network
from tofg_data.synth.signals import ALL_RED_S, GREEN, RED, YELLOW, YELLOW_S, build_signal_plan
from tofg_data.synth.traffic import STOP_SIGN, TrafficConfig, TrafficSim
from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.synth import polyline as pl


@pytest.fixture(scope="module", params=["us-nv-las-vegas-strip", "sg-one-north"])
def world(request):
    city = build_city(location(request.param), CityConfig(), np.random.default_rng(2))
    net = build_network(city)
    return city, net, build_signal_plan(city, net.fid)


def _axis_of(city, inter):
    """Approaches grouped by axis: opposite headings share one."""
    heading = {rb: float(pl.headings(city.lanes[city.roadblocks[rb].lanes[0]].points[-2:])[0])
               for rb in inter.approaches}
    axes = {}
    for rb in inter.approaches:
        for other, axis in list(axes.items()):
            if abs(abs(float(wrap_angle(heading[rb] - heading[other]))) - np.pi) < np.radians(40):
                axes[rb] = axis
                break
        else:
            axes[rb] = len(set(axes.values()))
    return axes


def test_green_only_for_one_axis_and_turns_across_traffic_yield(world):
    city, net, plan = world
    for inter in (i for i in city.intersections.values() if i.phases):
        axis = _axis_of(city, inter)
        cons = [f for f, o in city.lanes.items() if o.is_connector and o.intersection == inter.fid]
        rows = net.index_of(np.array(cons))
        approach = {f: city.roadblocks[city.lanes[city.lanes[f].exit_lane].roadblock].fid for f in cons}
        cycle = plan.cycle_s[rows[0]]
        for t in np.arange(0.0, cycle, 0.25):
            green = [f for f, r in zip(cons, rows) if plan.status(t)[r] == GREEN]
            assert len({axis[approach[f]] for f in green}) <= 1, (inter.fid, t)
            for f in green:
                if f in inter.permissive:
                    continue
                for g in green:  # a turn across traffic and oncoming traffic: only if it yields
                    if g in inter.permissive and approach[g] != approach[f]:
                        assert f in inter.permissive[g]


def test_every_signalised_connector_cycles_green_yellow_red(world):
    city, net, plan = world
    rows = np.flatnonzero(plan.signalised)
    assert len(rows)
    statuses = np.array([plan.status(t)[rows] for t in np.arange(0.0, 200.0, 0.1)])
    for col in statuses.T:
        assert {GREEN, YELLOW, RED} <= set(col.tolist())
        # yellow lasts YELLOW_S and always sits between green and red
        change = np.flatnonzero(col[1:] != col[:-1]) + 1
        for i in change:
            if col[i] == YELLOW:
                assert col[i - 1] == GREEN
            if col[i] == RED:
                assert col[i - 1] == YELLOW
    assert YELLOW_S == 3.0 and ALL_RED_S == 2.0


@pytest.fixture(scope="module")
def run(world):
    """120 s of traffic, with what every vehicle did at each step."""
    city, net, plan = world
    sim = TrafficSim(net, plan, TrafficConfig(vehicles_per_km_lane=16.0), np.random.default_rng(8))
    crossings = []  # a front bumper crossing a stop line: (status of the connector, stop state, control)
    min_gap = np.inf
    for _ in range(2400):
        obj, sign, nxt = sim.obj.copy(), sim.sign_state.copy(), sim.plan[:, 0].copy()
        front = sim.s + sim.length / 2
        status = plan.status(sim.t_s)
        sim.step()
        same = sim.obj == obj
        crossed = np.flatnonzero(same & (front < net.stop_s[obj]) & (sim.s + sim.length / 2 >= net.stop_s[obj])
                                 | net.is_connector[sim.obj] & ~net.is_connector[obj] & (front < net.stop_s[obj]))
        for k in crossed:
            crossings.append((int(status[nxt[k]]), int(sign[k]), int(net.control[obj[k]])))
        lead = sim.leader >= 0
        same = lead & (sim.obj == sim.obj[np.maximum(sim.leader, 0)]) & ~sim.lc_active
        if same.any():
            min_gap = min(min_gap, float(sim.gap[same].min()))
    return sim, crossings, min_gap


def test_vehicles_never_cross_a_stop_line_on_red_nor_unstopped_at_a_stop_sign(run):
    _, crossings, _ = run
    assert sum(control == 1 for *_, control in crossings) > 50
    assert sum(control == STOP_SIGN for *_, control in crossings) > 5
    assert all(status != RED for status, _, control in crossings if control == 1)
    assert all(sign == 2 for _, sign, control in crossings if control == STOP_SIGN)


def test_car_following_keeps_a_gap(run):
    _, _, min_gap = run
    assert min_gap > 0.0


def test_lane_changes_take_3_to_5_s_between_neighbours(run, world):
    sim, _, _ = run
    net = world[1]
    assert len(sim.lane_changes) > 20
    for lc in sim.lane_changes:
        assert 3.0 <= lc.duration_s <= 5.0
        assert lc.to_object == (net.left if lc.direction == "left" else net.right)[lc.from_object]
