"""Causal by construction: a planner's plan at step k is bit-identical whatever the log holds after
step k's lidar frame (every row perturbed, or the boxes, lights and poses dropped), for every
planner; the default auto-correction reads nothing after it either, while the oracle one does;
and Table IV's progress is the devkit's over every drive, at box centres."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tests.model.conftest import TINY_CONFIGS
from tests.model.attention.test_attention import save_run
from tests.model.simulation.test_closed_loop import PROTOCOL, first_world, with_stopped_vehicle
from tofg_data.scenes.scene_log import SceneLog
from tofg_model.models import MODELS
from tofg_model.simulation.config import CorrectionConfig
from tofg_model.simulation.maps import MapStore
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace
from tofg_model.simulation.planners.constant_velocity import ConstantVelocityPlanner
from tofg_model.simulation.planners.expert import ExpertPlanner
from tofg_model.simulation.planners.idm import IdmPlanner
from tofg_model.simulation.planners.model_planner import ModelPlanner
from tofg_model.simulation.planning_metrics import table_iv_metrics
from tofg_model.simulation.rollout import observe, roll_out
from tofg_model.simulation.world import ScenarioWorld

STEPS = (10, 35)  # the replans checked


def perturbed_after(log: SceneLog, frame: int, seed: int = 0) -> SceneLog:
    """``log`` with every row after lidar frame ``frame`` changed: the ego's state, its pose stream,
    every box (position, heading, velocity, size) and every light's status."""
    rng = np.random.default_rng(seed)
    f, b, light = frame + 1, int(log.box_start[frame + 1]), int(log.light_start[frame + 1])
    p = int(np.searchsorted(log.pose_timestamp_us, log.frame_timestamp_us[frame], side="right"))

    def noisy(values: np.ndarray, start: int, scale: float) -> np.ndarray:
        out = values.astype(np.float64, copy=True)
        out[start:] += rng.normal(0.0, scale, len(out) - start)
        return out

    status = log.light_status.copy()
    status[light:] = (status[light:] + 1) % 4
    return replace(log, ego_x=noisy(log.ego_x, f, 3.0), ego_y=noisy(log.ego_y, f, 3.0),
                   ego_yaw=noisy(log.ego_yaw, f, 0.5), ego_vx=noisy(log.ego_vx, f, 2.0),
                   ego_vy=noisy(log.ego_vy, f, 2.0), pose_x=noisy(log.pose_x, p, 3.0), pose_y=noisy(log.pose_y, p, 3.0),
                   pose_yaw=noisy(log.pose_yaw, p, 0.5), box_x=noisy(log.box_x, b, 5.0), box_y=noisy(log.box_y, b, 5.0),
                   box_yaw=noisy(log.box_yaw, b, 1.0), box_vx=noisy(log.box_vx, b, 3.0),
                   box_vy=noisy(log.box_vy, b, 3.0), box_length=np.abs(noisy(log.box_length, b, 1.0)),
                   box_width=np.abs(noisy(log.box_width, b, 0.5)), light_status=status)


def dropped_after(log: SceneLog, frame: int) -> SceneLog:
    """``log`` with no box or light after lidar frame ``frame`` and no ego pose after its time (the
    frames themselves stay: they are the simulation's clock; their ego is perturbed instead)."""
    b, light = int(log.box_start[frame + 1]), int(log.light_start[frame + 1])
    p = int(np.searchsorted(log.pose_timestamp_us, log.frame_timestamp_us[frame], side="right"))
    box_start, light_start = log.box_start.copy(), log.light_start.copy()
    box_start[frame + 1:], light_start[frame + 1:] = b, light
    kept = perturbed_after(log, frame, seed=1)
    return replace(kept, box_start=box_start, light_start=light_start,
                   **{name: getattr(log, name)[:b] for name in ("box_track", "box_x", "box_y", "box_yaw", "box_vx",
                                                                 "box_vy", "box_length", "box_width")},
                   light_connector_id=log.light_connector_id[:light], light_status=log.light_status[:light],
                   pose_timestamp_us=log.pose_timestamp_us[:p], pose_x=log.pose_x[:p], pose_y=log.pose_y[:p],
                   pose_yaw=log.pose_yaw[:p])


def simulated_past(world: ScenarioWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An ego that is not the expert: its logged drive pushed 0.6 m left and turned a little."""
    e = world.expert
    return e.x - 0.6 * np.sin(e.yaw), e.y + 0.6 * np.cos(e.yaw), e.yaw + 0.02


@pytest.fixture(scope="module")
def world(city_scenes, city_scenarios) -> ScenarioWorld:
    return first_world(city_scenes, city_scenarios, "us-pa-pittsburgh-hazelwood", moving_m=20.0, within_s=8.0)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("causal")
    return {name: save_run(root / name / "best.pt", name) for name in sorted(set(MODELS) & set(TINY_CONFIGS))}


def test_every_trainable_model_is_checked():
    assert set(MODELS) <= set(TINY_CONFIGS)


def _planners(city_scenes, checkpoints, static_cache) -> dict[str, object]:
    maps = MapStore(city_scenes, static_cache)
    return {"constant-velocity": ConstantVelocityPlanner(), "idm": IdmPlanner(),
            **{name: ModelPlanner(path, maps) for name, path in checkpoints.items()},
            "tofg-gat, rolled out through the bicycle": ModelPlanner(checkpoints["tofg-gat"], maps, rollout="bicycle")}


@pytest.mark.parametrize("planner_name", ["constant-velocity", "idm", *sorted(set(MODELS) & set(TINY_CONFIGS)),
                                          "tofg-gat, rolled out through the bicycle"])
def test_no_planner_plans_differently_when_the_log_after_t_changes_or_goes(world, city_scenes, checkpoints,
                                                                          planner_name, city_static):
    planner = _planners(city_scenes, checkpoints, city_static)[planner_name]
    planner.prepare(world.log.location)
    x, y, yaw = simulated_past(world)
    for k in STEPS:
        frame = int(world.frames[k])
        base = observe(world, k, x, y, yaw)
        assert len(base.log.frame_timestamp_us) == frame + 1  # nothing after t is handed over
        assert base.log.pose_timestamp_us[-1] <= base.log.frame_timestamp_us[-1]
        plan, _ = planner.plan(base)
        for changed in (perturbed_after(world.log, frame), dropped_after(world.log, frame)):
            other, _ = planner.plan(observe(replace(world, log=changed), k, x, y, yaw))
            for field in ("time_s", "x", "y", "yaw"):
                assert np.array_equal(getattr(plan, field), getattr(other, field)), (planner_name, k, field)
        # and the future is really different there: the check could fail
        assert not np.array_equal(perturbed_after(world.log, frame).box_x, world.log.box_x)


def test_the_expert_is_an_oracle_apart_that_takes_no_planner_input():
    expert = ExpertPlanner()
    assert not hasattr(expert, "plan") and hasattr(expert, "replay") and expert.corrected is False


def _appearing_car(world: ScenarioWorld, ego: EgoTrace, k: int) -> ScenarioWorld:
    """``world`` with a parked car 8 m ahead of ``ego``'s rear axle at step k (its front bumper is
    4.05 m ahead: a 1.45 m gap), logged only after step k's frame: before, it stands 1 km away, out
    of every check's reach (it was hidden: a real planner cannot know it at step k)."""
    log = with_stopped_vehicle(world.log, ego.x[k] + 8.0 * np.cos(ego.yaw[k]), ego.y[k] + 8.0 * np.sin(ego.yaw[k]),
                               ego.yaw[k])
    car = len(log.track_token) - 1
    rows = np.flatnonzero((log.box_track == car) & (np.arange(len(log.box_track)) < log.box_start[world.frames[k] + 1]))
    box_x = log.box_x.copy()
    box_x[rows] += 1000.0
    return replace(world, log=replace(log, box_x=box_x))


@pytest.mark.parametrize(("mode", "controller", "same"), [("causal", "perfect", True), ("off", "perfect", True),
                                                         ("oracle", "perfect", False), ("causal", "lqr", True),
                                                         ("oracle", "lqr", False)])
def test_the_default_correction_does_not_see_the_future_and_the_oracle_does(world, mode, controller, same):
    k = 20  # a replan step
    config = replace(PROTOCOL, correction=CorrectionConfig(mode=mode), controller=controller)
    base = roll_out(world, ConstantVelocityPlanner(), config)
    assert base.ego.speed_mps[k] > 5.0  # it would reach the car before the next replan
    changed = roll_out(_appearing_car(world, base.ego, k), ConstantVelocityPlanner(), config)
    # the states up to the next replan depend only on what was known at step k
    upto = k + PROTOCOL.steps_per_replan + 1
    assert all(np.array_equal(getattr(base.ego, f)[:upto], getattr(changed.ego, f)[:upto])
               for f in ("x", "y", "yaw")) == same
    r = k // PROTOCOL.steps_per_replan
    if mode == "oracle" and controller == "perfect":  # it saw the hidden car and stopped short at step k
        assert changed.fraction[r] < 1 == base.fraction[r]
    if mode == "oracle" and controller == "lqr":  # its 3 s look ahead sees more of the log: the car too
        assert changed.fraction[r] < base.fraction[r]
    assert CorrectionConfig().mode == "causal"


def test_relative_progress_is_the_devkits_over_every_drive_at_the_box_centre():
    t = np.arange(11) * 0.1
    expert = EgoTrace(time_s=t, x=0.04 * t, y=np.zeros(11), yaw=np.zeros(11))  # waits: 4 cm nearer
    still = EgoTrace(time_s=t, x=np.zeros(11), y=np.zeros(11), yaw=np.zeros(11))
    goal = np.array([100.0, 0.0])
    # both floored at 0.1 m: 0.1 / 0.1, defined (the 5 m rule used to drop this drive)
    assert table_iv_metrics(still, expert, goal).progress_to_goal_ratio == 1.0
    ahead = EgoTrace(time_s=t, x=3.0 * t, y=np.zeros(11), yaw=np.zeros(11))
    assert table_iv_metrics(ahead, expert, goal).progress_to_goal_ratio == pytest.approx(3.0 / 0.1)
    # distances and errors from the box centre, 1.461 m ahead of the rear axle
    table = table_iv_metrics(still, expert, goal)
    assert table.goal_max_m == pytest.approx(100.0 - 1.461) and table.l2_max_m == pytest.approx(0.04)
    turned = EgoTrace(time_s=t, x=np.zeros(11), y=np.zeros(11), yaw=np.full(11, np.pi / 2))
    # the centres of two boxes on one rear axle, one turned 90 degrees: 1.461 * sqrt(2) apart
    assert table_iv_metrics(turned, still, goal).l2_max_m == pytest.approx(1.461 * np.sqrt(2))
