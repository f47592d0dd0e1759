"""Scenario tags the simulator can state honestly, from the ego's recorded state.

nuPlan's tags come from offline scenario miners whose thresholds are not published; the ones
here are our own and are listed in data_cards/synth.md. Each tag marks the lidar frames where
its condition holds (the ``starting_*`` tags mark the first frame of the manoeuvre).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.synth.network import CONTROL_CODES, MOVEMENT_CODES

STATIONARY_MPS = 0.1
LOW_SPEED_MPS = (0.3, 2.8)  # roughly walking to 10 km/h
MEDIUM_SPEED_MPS = (8.0, 12.5)
HIGH_SPEED_MPS = 12.5
LEAD_GAP_M = 30.0
NO_LEAD_GAP_M = 60.0
LONG_VEHICLE_M = 8.0
NEAR_RADIUS_M = 30.0
NEAR_VEHICLES = 6
NEAR_PEDESTRIANS = 3
STOP_LINE_NEAR_M = 25.0


@dataclass
class EgoFrames:
    """Per lidar frame: what the tags look at."""

    speed: np.ndarray
    obj_is_connector: np.ndarray
    control: np.ndarray  # control code of the ego's object
    movement: np.ndarray  # movement code of the ego's object (connectors)
    obj: np.ndarray
    in_two_lanes: np.ndarray
    lc_left: np.ndarray  # direction of the ongoing lane change
    leader: np.ndarray  # actor id of the lead vehicle, -1 if none
    leader_gap: np.ndarray
    leader_length: np.ndarray
    leader_is_bike: np.ndarray
    to_stop_line: np.ndarray  # metres to the stop line ahead (inf if none)
    next_red: np.ndarray  # the connector ahead is red
    vehicles_near: np.ndarray
    pedestrians_near: np.ndarray


def scenario_tags(f: EgoFrames) -> list[tuple[np.ndarray, str, np.ndarray]]:
    """(frame indices, tag type, agent actor id per frame or -1) for every tag type that fires."""
    n = len(f.speed)
    none = np.full(n, -1)
    on_lane = ~f.obj_is_connector
    stationary = f.speed < STATIONARY_MPS
    has_lead = f.leader_gap < LEAD_GAP_M
    entered = np.concatenate([[False], f.obj[1:] != f.obj[:-1]]) & f.obj_is_connector
    signal, stop = CONTROL_CODES["signal"], CONTROL_CODES["stop"]
    near_light = on_lane & (f.control == signal) & (f.to_stop_line < STOP_LINE_NEAR_M)
    lead = np.where(has_lead, f.leader, -1)
    conditions = {
        "changing_lane": (f.in_two_lanes, none),
        "changing_lane_to_left": (f.in_two_lanes & f.lc_left, none),
        "changing_lane_to_right": (f.in_two_lanes & ~f.lc_left, none),
        "changing_lane_with_lead": (f.in_two_lanes & has_lead, lead),
        "stationary": (stationary, none),
        "stationary_in_traffic": (stationary & has_lead & (f.leader_gap < 10.0) & ~near_light, lead),
        "stationary_at_traffic_light_with_lead": (stationary & near_light & has_lead & (f.leader_gap < 10.0), lead),
        "stationary_at_traffic_light_without_lead": (stationary & near_light & ~(f.leader_gap < 10.0), none),
        "on_intersection": (f.obj_is_connector, none),
        "on_traffic_light_intersection": (f.obj_is_connector & (f.control == signal), none),
        "on_all_way_stop_intersection": (f.obj_is_connector & (f.control == stop), none),
        "starting_left_turn": (entered & (f.movement == MOVEMENT_CODES["left"]), none),
        "starting_right_turn": (entered & (f.movement == MOVEMENT_CODES["right"]), none),
        "starting_straight_traffic_light_intersection_traversal":
            (entered & (f.movement == MOVEMENT_CODES["straight"]) & (f.control == signal), none),
        "starting_straight_stop_sign_intersection_traversal":
            (entered & (f.movement == MOVEMENT_CODES["straight"]) & (f.control == stop), none),
        "following_lane_with_lead": (on_lane & ~f.in_two_lanes & has_lead & ~stationary, lead),
        "following_lane_without_lead": (on_lane & ~f.in_two_lanes & (f.leader_gap > NO_LEAD_GAP_M) & ~stationary, none),
        "behind_long_vehicle": (has_lead & (f.leader_length > LONG_VEHICLE_M), lead),
        "behind_bike": (has_lead & f.leader_is_bike, lead),
        "low_magnitude_speed": ((f.speed > LOW_SPEED_MPS[0]) & (f.speed < LOW_SPEED_MPS[1]), none),
        "medium_magnitude_speed": ((f.speed > MEDIUM_SPEED_MPS[0]) & (f.speed < MEDIUM_SPEED_MPS[1]), none),
        "high_magnitude_speed": (f.speed > HIGH_SPEED_MPS, none),
        "near_multiple_vehicles": (f.vehicles_near >= NEAR_VEHICLES, none),
        "near_multiple_pedestrians": (f.pedestrians_near >= NEAR_PEDESTRIANS, none),
        "stopping_at_traffic_light_without_lead":
            (near_light & f.next_red & ~stationary & (f.speed < 8.0) & ~has_lead, none),
        "stopping_at_traffic_light_with_lead":
            (near_light & f.next_red & ~stationary & (f.speed < 8.0) & has_lead, lead),
    }
    out = []
    for tag, (mask, agent) in conditions.items():
        frames = np.flatnonzero(mask)
        if len(frames):
            out.append((frames, tag, agent[frames]))
    return out
