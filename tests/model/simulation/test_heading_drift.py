"""heading_drift on the hand-built road (two straight lanes along +x): exact angles for drives whose
heading and motion are known, the stretches of the drive kept apart, states too slow or off the
lanes left out; and simulate.md's section from it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tofg_model.simulation.heading_drift import heading_drift
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace
from tofg_model.simulation.report import heading_lines

from .worlds import DT_S, STEPS, road


def _drive(speed_mps: float, motion_deg: float, yaw_deg: np.ndarray | float, y0: float = 0.0) -> EgoTrace:
    """Rear axle from (10, y0) moving at ``speed_mps`` in direction ``motion_deg``, heading ``yaw_deg``."""
    t = np.arange(STEPS) * DT_S
    motion = math.radians(motion_deg)
    yaw = np.radians(np.broadcast_to(yaw_deg, t.shape).astype(np.float64))
    return EgoTrace(time_s=t, x=10 + speed_mps * t * math.cos(motion), y=y0 + speed_mps * t * math.sin(motion), yaw=yaw)


@settings(max_examples=25, deadline=None)
@given(slide_deg=st.floats(-30, 30), speed=st.floats(3, 12))
def test_a_drive_along_its_lane_sliding_at_a_fixed_angle(slide_deg: float, speed: float) -> None:
    # moving along the lane, heading turned by slide_deg: off the motion and off the lane by |slide|
    drift = heading_drift(_drive(speed, 0.0, slide_deg), road())
    assert drift["vs_motion_deg"] == pytest.approx(abs(slide_deg), abs=1e-9)
    assert drift["vs_lane_deg"] == pytest.approx([abs(slide_deg)] * 3, abs=1e-9)


def test_a_vehicle_that_moves_along_its_heading_at_an_angle_to_the_lane() -> None:
    # heading and motion 4 degrees to the lane (1.4 m of drift a 20 m stretch: it stays in lane 0 for 5 s)
    drift = heading_drift(_drive(4.0, 4.0, 4.0), road())
    assert drift["vs_motion_deg"] == pytest.approx(0.0, abs=1e-9)
    assert drift["vs_lane_deg"][0] == pytest.approx(4.0, abs=1e-9)


def test_the_stretches_of_a_drive_are_kept_apart() -> None:
    # heading along the lane for the first 5 s, then 3 degrees off, then 9 degrees off from 10 s
    t = np.arange(STEPS) * DT_S
    yaw = np.where(t < 5, 0.0, np.where(t < 10, 3.0, 9.0))
    drift = heading_drift(_drive(8.0, 0.0, yaw), road())
    assert drift["vs_lane_deg"] == pytest.approx([0.0, 3.0, 9.0], abs=1e-9)
    # over the whole drive: 49 states 0 off the motion, 50 states 3 off and 101 states 9 off
    assert drift["vs_motion_deg"] == pytest.approx(9.0, abs=1e-9)


def test_standing_and_off_lane_states_are_left_out() -> None:
    standing = heading_drift(_drive(1.0, 0.0, 20.0), road())  # 1 m/s: below MOVING_MPS
    assert standing == {"vs_motion_deg": None, "vs_lane_deg": [None, None, None]}
    off_road = heading_drift(_drive(8.0, 0.0, 5.0, y0=-20.0), road())  # parallel to the road, 20 m beside it
    assert off_road["vs_motion_deg"] == pytest.approx(5.0, abs=1e-9)
    assert off_road["vs_lane_deg"] == [None, None, None]


def test_simulate_md_averages_the_drives_and_skips_records_without_it() -> None:
    planners = [{"spec": "a", "label": "a"}]
    runs = [{"heading": {"vs_motion_deg": 1.0, "vs_lane_deg": [2.0, None, 6.0]}},
            {"heading": {"vs_motion_deg": 3.0, "vs_lane_deg": [4.0, None, 6.0]}}]
    lines = heading_lines(planners, lambda spec: runs)
    assert lines[1] == "## Heading drift"
    assert lines[-4:] == ["| the direction of motion | 2.00 ± 1.00 |", "| its lane, 0-5 s | 3.00 ± 1.00 |",
                          "| its lane, 5-10 s | n/a |", "| its lane, from 10 s | 6.00 ± 0.00 |"]
    assert heading_lines(planners, lambda spec: [{}]) == []
