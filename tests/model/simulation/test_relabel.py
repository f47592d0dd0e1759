"""DAgger's relabelling: the expert replayed is labelled with exactly the log's own target; an ego
ahead of a waiting expert is told to wait, one behind a moving expert to drive its distances, one
beside the path to come back over the recovery distance (never sideways at a standstill); states
too far from the path are not labelled."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from tofg_data.scenes.scene_log import SceneLog
from tofg_data.tofg.build import future_targets
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.occupants import origin_of
from tofg_model.simulation.relabel import EXTEND_M, ExpertPath, RelabelConfig, relabelled_target

STEP_S, STEPS = 0.5, 12
CONFIG = RelabelConfig()


def straight_path(speed_mps: float, seconds: float = 20.0) -> ExpertPath:
    """An expert along +x at constant ``speed_mps`` from x = 0, poses every 0.01 s from t = 0."""
    t_us = np.arange(0, int(seconds * 100) + 1) * 10_000
    x = speed_mps * t_us / 1e6
    if speed_mps == 0:  # a standing expert: one point of path
        s = np.array([-EXTEND_M, 0.0, EXTEND_M])
        return ExpertPath(s_m=s, x=s.copy(), y=np.zeros(3), yaw=np.zeros(3), time_us=t_us, station_m=np.zeros(len(t_us)))
    s = np.concatenate([[-EXTEND_M], x, [x[-1] + EXTEND_M]])
    return ExpertPath(s_m=s, x=s.copy(), y=np.zeros(len(s)), yaw=np.zeros(len(s)), time_us=t_us, station_m=x)


def label(path: ExpertPath, t_s: float, x: float, y: float, yaw: float = 0.0) -> np.ndarray | None:
    return relabelled_target(path, int(t_s * 1e6), x, y, yaw, STEP_S, STEPS, CONFIG)


def test_the_expert_replayed_gets_the_logs_own_target(city_scenes):
    """On every log of the four cities, at anchors 1 s apart: the target equals build's, the log's."""
    config = TofgConfig()
    for part in sorted((city_scenes / "frames").glob("location=*/log=*")):
        location, name = part.parent.name.split("=", 1)[1], part.name.split("=", 1)[1]
        log = SceneLog.read(city_scenes, location, name)
        t = log.frame_timestamp_us
        path = ExpertPath.of_log(log, int(t[0]), int(t[-1]))
        last = np.searchsorted(t, t[-1] - 6.5e6)
        for frame in range(0, last, 20):
            o = origin_of(log, frame)
            ours = relabelled_target(path, int(t[frame]), o.x, o.y, o.yaw, STEP_S, STEPS, CONFIG)
            np.testing.assert_allclose(ours, future_targets(log, o, config), atol=1e-4)


def test_an_ego_ahead_of_a_waiting_expert_is_told_to_wait():
    target = label(straight_path(0.0), 5.0, 2.5, 0.0)  # crept 2.5 m past where the expert stands
    np.testing.assert_allclose(target, np.zeros((STEPS, 3)), atol=1e-9)


def test_an_ego_ahead_of_a_moving_expert_holds_until_the_expert_passes_it():
    target = label(straight_path(2.0), 5.0, 13.0, 0.0)  # the expert is at 10 m and passes 13 m at 6.5 s
    expected_x = np.maximum(0.0, 10.0 + 2.0 * STEP_S * np.arange(1, STEPS + 1) - 13.0)
    np.testing.assert_allclose(target[:, 0], expected_x, atol=1e-6)
    np.testing.assert_allclose(target[:, 1:], 0.0, atol=1e-9)


def test_an_ego_behind_a_moving_expert_drives_its_distances_and_never_reverses():
    target = label(straight_path(5.0), 4.0, 12.0, 0.0)  # 8 m behind the expert's 20 m
    np.testing.assert_allclose(target[:, 0], 5.0 * STEP_S * np.arange(1, STEPS + 1), atol=1e-6)


def test_a_lateral_offset_recovers_over_the_recovery_distance():
    target = label(straight_path(5.0), 4.0, 20.0, 1.0)  # level with the expert, 1 m to its left
    recovery_m = 5.0 * CONFIG.recovery_s  # 15 m: more than min_recovery_m
    covered = 5.0 * STEP_S * np.arange(1, STEPS + 1)
    u = np.clip(covered / recovery_m, 0, 1)
    np.testing.assert_allclose(target[:, 0], covered, atol=1e-6)
    np.testing.assert_allclose(target[:, 1], -1.0 + (1.0 - u * u * (3 - 2 * u)), atol=1e-6)  # from -1 m back to 0
    assert np.all(target[:, 2] <= 1e-9) and target[-1, 2] == pytest.approx(0.0, abs=1e-9)  # turning right, then level
    standing = label(straight_path(0.0), 4.0, 0.0, 1.0)  # beside a standing expert: no slide sideways
    np.testing.assert_allclose(standing, np.zeros((STEPS, 3)), atol=1e-9)


@pytest.mark.parametrize("x, y, yaw", [(20.0, 3.5, 0.0), (20.0, 0.0, 0.9)])
def test_a_state_too_far_from_the_path_is_not_labelled(x, y, yaw):
    assert label(straight_path(5.0), 4.0, x, y, yaw) is None


@pytest.mark.parametrize("settings", [{"max_offset_m": 0.0}, {"max_heading_rad": 4.0}, {"recovery_s": -1.0},
                                      {"min_recovery_m": float("nan")}, {"max_offset_m": "3"}])
def test_bad_settings_are_refused(settings):
    with pytest.raises(ValueError, match="RelabelConfig"):
        RelabelConfig(**settings)


def test_a_window_without_poses_is_refused(city_scenes):
    part = sorted((city_scenes / "frames").glob("location=*/log=*"))[0]
    log = SceneLog.read(city_scenes, part.parent.name.split("=", 1)[1], part.name.split("=", 1)[1])
    with pytest.raises(ValueError, match="no ego pose"):
        ExpertPath.of_log(log, int(log.pose_timestamp_us[-1]) + 1, int(log.pose_timestamp_us[-1]) + 2)
