"""Closed-loop simulation end to end on real synthetic scenes of all four cities: the expert replayed
through the whole loop is exact and clean; a plan off the road is corrected and counted; a vehicle
put in the expert's way is hit without the correction (and classified as the devkit does) and
avoided with it; runs are deterministic and the same on 1 and 2 workers; the command writes its
three files."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import shapely
import torch
from typer.testing import CliRunner

from tofg_cli.model import app
from tests.model.conftest import TINY_CONFIGS
from tests.model.attention.test_attention import save_run
from tests.model.data.test_dataset import FAST
from tofg_data.nuplan.locations import LOCATIONS
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.tofg.build import build_tofg
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.geometry import rotate
from tofg_model.data import collate
from tofg_model.models import MODELS, REFERENCES, TOFG_READERS, build_model
from tofg_model.simulation.config import CorrectionConfig, SimulationConfig
from tofg_model.simulation.ego_log import simulated_log
from tofg_model.simulation.maps import MapStore
from tofg_model.simulation.nuplan_metrics import nuplan_metrics
from tofg_model.simulation.nuplan_metrics.collisions import CollisionType
from tofg_model.simulation.plan import Plan, plan_from_ego_frame
from tofg_model.simulation.planners.base import PlannerInput, PlanTiming
from tofg_model.simulation.planners.constant_velocity import ConstantVelocityPlanner
from tofg_model.simulation.planners.expert import ExpertPlanner
from tofg_model.simulation.planners.idm import EGO_FRONT_M, IdmPlanner, lane_path
from tofg_model.simulation.planning_metrics import table_iv_metrics
from tofg_model.simulation.rollout import roll_out
from tofg_model.simulation.run import simulate
from tofg_model.simulation.scenarios import draw_scenarios
from tofg_model.simulation.world import ScenarioWorld, load_world, scene_goals

PNG = b"\x89PNG\r\n\x1a\n"
PROTOCOL = SimulationConfig()  # 20 s, replans every 0.5 s, correction on
NO_CORRECTION = replace(PROTOCOL, correction=CorrectionConfig(mode="off"))


def first_world(scenes: Path, scenarios: Path, location: str, config: SimulationConfig = PROTOCOL,
                moving_m: float = 0.0, within_s: float = 20.0) -> ScenarioWorld:
    """The earliest scenario of ``location`` that fits ``config`` and in which the expert moves at
    least ``moving_m`` in its first ``within_s``."""
    maps = MapStore(scenes, scenes.parent / "static")
    rows = pl.read_parquet(scenarios).filter(pl.col("location") == location).sort("anchor_timestamp_us").to_dicts()
    log = SceneLog.read(scenes, location, rows[0]["log"])
    for row in rows:
        try:
            world = load_world(row, log, maps.lanes(location), maps.drivable(location), TofgConfig(), config,
                               scene_goals(scenes, location, row["log"]))
        except Exception:  # noqa: BLE001 - the history or the duration does not fit: try the next
            continue
        e = world.expert
        k = int(round(within_s / config.step_s))
        if np.hypot(e.x[k] - e.x[0], e.y[k] - e.y[0]) >= moving_m:
            return world
    raise AssertionError(f"no scenario of {location} fits")


@pytest.mark.parametrize("location", [loc.map_name for loc in LOCATIONS])
def test_the_expert_through_the_whole_loop_is_exact_and_clean_in_every_city(city_scenes, city_scenarios, location):
    world = first_world(city_scenes, city_scenarios, location, moving_m=5.0)
    rollout = roll_out(world, ExpertPlanner(), PROTOCOL)
    assert len(rollout.ego.x) == PROTOCOL.steps + 1 == 201
    goal, kind = world.goal("mission")
    assert kind == "mission" and np.array_equal(goal, world.mission_goal) and np.isfinite(goal).all()
    table = table_iv_metrics(rollout.ego, world.expert, goal[:2])
    assert table.l2_max_m == table.l2_yaw_max == table.l2_yaw_sum == 0.0
    assert table.progress_to_goal_ratio == 1.0
    # the states' speed: the log's at the start, then the straight motion's that reached each state
    f0, e = world.frames[0], world.expert
    assert rollout.ego.speed_mps[0] == np.hypot(world.log.ego_vx[f0], world.log.ego_vy[f0])
    np.testing.assert_array_equal(rollout.ego.speed_mps[1:], np.hypot(np.diff(e.x), np.diff(e.y)) / np.diff(e.time_s))
    scores = nuplan_metrics(rollout.ego, world.agents, world.expert, world.lanes, world.drivable.union)
    assert scores.ego_progress_along_expert_route.score == 1.0
    assert len(scores.no_ego_at_fault_collisions.step) == 0  # no collision at all, at fault or not
    assert scores.drivable_area_compliance.score == 1.0
    assert scores.drivable_area_compliance.max_distance_m < 0.3
    assert scores.driving_direction_compliance.score == 1.0
    assert rollout.corrections == 0 and list(rollout.replan_step) == list(range(0, 200, 5))


class DriftPlanner:
    """Keeps its speed (at least 5 m/s) and slides left at 3 m/s: off the road within seconds."""

    name = "drift"
    corrected = True

    def prepare(self, location: str) -> None:
        pass

    def plan(self, state: PlannerInput) -> tuple[Plan, PlanTiming]:
        t = np.arange(1, 13) * 0.5
        speed = max(5.0, float(np.hypot(*state.ego_velocity)))
        poses = np.stack([speed * t, 3.0 * t, np.zeros(12)], axis=1)
        return plan_from_ego_frame(poses, 0.5, *state.ego_pose), PlanTiming()


def test_a_plan_that_leaves_the_road_is_corrected_and_counted(city_scenes, city_scenarios):
    world = first_world(city_scenes, city_scenarios, "us-nv-las-vegas-strip")
    corrected = roll_out(world, DriftPlanner(), PROTOCOL)
    free = roll_out(world, DriftPlanner(), NO_CORRECTION)
    score = {name: nuplan_metrics(r.ego, world.agents, world.expert, world.lanes, world.drivable.union)
             for name, r in (("corrected", corrected), ("free", free))}
    assert free.corrections == 0 and score["free"].drivable_area_compliance.score == 0.0
    assert score["free"].drivable_area_compliance.max_distance_m > 5.0
    assert corrected.corrections > 0 and corrected.corrections == int((corrected.fraction < 1).sum())
    assert "road" in set(corrected.reason) and set(free.reason) == {""}
    assert score["corrected"].drivable_area_compliance.score == 1.0
    assert score["corrected"].drivable_area_compliance.max_distance_m < 0.3


def with_stopped_vehicle(log: SceneLog, x: float, y: float, yaw: float) -> SceneLog:
    """``log`` with one more track: a parked 5 x 2 m vehicle at (x, y) in every frame."""
    frames = len(log.frame_timestamp_us)
    track = len(log.track_token)  # its token sorts last, so its index is the last
    counts = np.diff(log.box_start)
    insert_at = log.box_start[1:]  # the end of each frame's rows: the rows stay sorted by track

    def column(values: np.ndarray, value: float | int) -> np.ndarray:
        return np.insert(values, insert_at, np.full(frames, value, dtype=values.dtype))

    return replace(
        log, track_token=np.append(log.track_token, "f" * 32), track_category=np.append(log.track_category, "vehicle"),
        box_start=np.concatenate([[0], np.cumsum(counts + 1)]), box_track=column(log.box_track, track),
        box_x=column(log.box_x, x), box_y=column(log.box_y, y), box_yaw=column(log.box_yaw, yaw),
        box_vx=column(log.box_vx, 0.0), box_vy=column(log.box_vy, 0.0), box_length=column(log.box_length, 5.0),
        box_width=column(log.box_width, 2.0))


@pytest.mark.parametrize("controller", ["perfect", "lqr"])
def test_a_vehicle_in_the_way_is_hit_without_the_correction_and_avoided_with_it(city_scenes, city_scenarios,
                                                                                controller):
    # with nuPlan's controller a stop's slow tail (the tracker's proportional stop) rolled the ego
    # into the car while the check ended where the tracked drive did
    world = first_world(city_scenes, city_scenarios, "us-pa-pittsburgh-hazelwood", moving_m=20.0, within_s=8.0)
    e = world.expert
    ahead = 25.0  # m straight ahead of the start, where constant velocity drives
    blocked = replace(world, log=with_stopped_vehicle(world.log, e.x[0] + ahead * np.cos(e.yaw[0]),
                                                      e.y[0] + ahead * np.sin(e.yaw[0]), e.yaw[0]))
    parked = len(blocked.log.track_token) - 1

    def collisions(config: SimulationConfig):
        rollout = roll_out(blocked, ConstantVelocityPlanner(), replace(config, controller=controller))
        scores = nuplan_metrics(rollout.ego, blocked.agents, e, blocked.lanes, blocked.drivable.union)
        return rollout, scores.no_ego_at_fault_collisions

    hit, without = collisions(NO_CORRECTION)
    # the first thing it hits, once though the boxes overlap for many steps (then it drives on into others)
    assert without.track[0] == parked and list(without.track).count(parked) == 1
    assert without.kind[0] == CollisionType.STOPPED_TRACK and without.at_fault[0]
    assert without.category[0] == "vehicle" and without.score == 0.0 and hit.corrections == 0
    avoided, corrected = collisions(PROTOCOL)
    assert parked not in corrected.track
    # slowed or stopped for it, and standing before it at the end
    assert avoided.corrections >= 1 and "agent" in set(avoided.reason) and avoided.ego.speed_mps[-1] < 0.05
    # the expert is the log: never corrected, so it drives into the parked car
    expert = roll_out(blocked, ExpertPlanner(), PROTOCOL)
    assert expert.corrections == 0 and table_iv_metrics(expert.ego, e, blocked.mission_goal[:2]).l2_max_m == 0.0


def test_idm_follows_its_lane_and_stops_behind_a_parked_car_without_any_correction(city_scenes, city_scenarios):
    world = first_world(city_scenes, city_scenarios, "us-pa-pittsburgh-hazelwood", moving_m=20.0, within_s=8.0)
    e = world.expert
    rows = lane_path(world.lanes, e.x[0], e.y[0], e.yaw[0], world.route, 200.0)
    path = shapely.LineString(np.concatenate([shapely.get_coordinates(world.lanes.centerline[r]) for r in rows]))
    s0 = path.project(shapely.Point(e.x[0], e.y[0]))
    (px, py), (qx, qy) = shapely.get_coordinates(path.interpolate([s0 + 40.0, s0 + 41.0]))
    blocked = replace(world, log=with_stopped_vehicle(world.log, px, py, float(np.arctan2(qy - py, qx - px))))
    rollout = roll_out(blocked, IdmPlanner(), NO_CORRECTION)
    scores = nuplan_metrics(rollout.ego, blocked.agents, e, blocked.lanes, blocked.drivable.union)
    assert len(blocked.log.track_token) - 1 not in scores.no_ego_at_fault_collisions.track
    assert scores.drivable_area_compliance.score == 1.0 and rollout.corrections == 0
    # it stopped: the front bumper behind the parked car's rear (2.5 m behind its centre) by about the minimum gap
    front = path.project(shapely.Point(rollout.ego.x[-1], rollout.ego.y[-1])) + EGO_FRONT_M
    assert 0.0 < (s0 + 40.0 - 2.5) - front < 3.0
    assert np.hypot(rollout.ego.x[-1] - rollout.ego.x[-11], rollout.ego.y[-1] - rollout.ego.y[-11]) < 0.05


def test_the_simulated_log_holds_the_simulated_ego_and_its_velocity(city_scenes, city_scenarios):
    world = first_world(city_scenes, city_scenarios, "us-ma-boston")
    frames = world.frames[:4]
    x, y = world.expert.x[:4] + np.array([0, 1.0, 2.5, 4.0]), world.expert.y[:4] + np.array([0, 0.5, 1.0, 1.5])
    yaw = world.expert.yaw[:4] + np.array([0, 0.1, 0.2, 0.3])
    log = simulated_log(world.log, frames, x, y, yaw)
    assert np.array_equal(log.ego_x[frames], x) and np.array_equal(log.ego_y[frames], y)
    np.testing.assert_allclose(log.ego_yaw[frames], yaw, atol=1e-12)
    t = world.log.frame_timestamp_us
    dt = (t[frames[2]] - t[frames[1]]) / 1e6
    bvx, bvy = rotate((x[2] - x[1]) / dt, (y[2] - y[1]) / dt, -yaw[2])
    np.testing.assert_allclose([log.ego_vx[frames[2]], log.ego_vy[frames[2]]], [bvx, bvy], atol=1e-9)
    between = frames[1] + 1  # 20 Hz lidar, 10 Hz steps: a frame half-way
    frac = (t[between] - t[frames[1]]) / (t[frames[2]] - t[frames[1]])
    assert log.ego_x[between] == pytest.approx(x[1] + (x[2] - x[1]) * frac, abs=1e-9)
    untouched = slice(0, frames[0] + 1), slice(frames[-1] + 1, None)
    for part in untouched:
        assert np.array_equal(log.ego_x[part], world.log.ego_x[part])


def test_the_draw_is_seeded_and_takes_drives_that_fit_and_do_not_overlap(city_scenes, city_scenarios):
    config = SimulationConfig(num=6, duration_s=10.0)
    rows = draw_scenarios(city_scenes, city_scenarios, "test", config, TofgConfig())
    assert rows == draw_scenarios(city_scenes, city_scenarios, "test", config, TofgConfig())
    assert rows != draw_scenarios(city_scenes, city_scenarios, "test", replace(config, seed=1), TofgConfig())
    assert len(rows) == 6
    for a in rows:
        for b in rows:
            if a is not b and a["log"] == b["log"]:
                assert abs(a["anchor_timestamp_us"] - b["anchor_timestamp_us"]) >= 10e6
    with pytest.raises(ValueError, match="no scenarios in split 'val'"):
        draw_scenarios(city_scenes, city_scenarios, "val", config, TofgConfig())


@pytest.mark.parametrize("name", sorted((set(MODELS) | set(REFERENCES)) - TOFG_READERS))
def test_a_model_that_does_not_read_the_tofg_predicts_the_same_without_it(city_scenes, city_scenarios, name,
                                                                         city_static):
    """What lets closed loop skip the TOFG rebuild for the baselines."""
    world = first_world(city_scenes, city_scenarios, "sg-one-north")
    static = MapStore(city_scenes, city_static).static("sg-one-north", FAST)
    frame = int(world.frames[10])
    full = build_tofg(static, world.log, frame, FAST)
    bare = build_tofg(static, world.log, frame, FAST, with_graph=False)
    assert len(bare["node_features"]) == 0 < len(full["node_features"])
    torch.manual_seed(0)
    model = build_model(name, TINY_CONFIGS.get(name)).eval()
    with torch.inference_mode():
        assert torch.equal(model(collate([full])), model(collate([bare])))


def without_timings(record: dict) -> list:
    """The results with the wall-clock fields removed: what must not depend on the machine."""
    out = []
    for result in record["results"]:
        runs = [{k: v for k, v in run.items() if k != "wall_s"} for run in result["runs"]]
        for run in runs:
            run["replans"] = {k: v for k, v in run["replans"].items() if k not in ("build_s", "inference_s")}
        out.append({**result, "runs": runs})
    return out


DETERMINISM = SimulationConfig(num=2, duration_s=6.0, seed=3)


@pytest.fixture(scope="module")
def planners(tmp_path_factory) -> tuple[str, ...]:
    checkpoint = save_run(tmp_path_factory.mktemp("simulate") / "run" / "best.pt", "tofg-gat")
    return ("expert", "constant-velocity", "idm", str(checkpoint))


@pytest.fixture(scope="module")
def one_worker(city_scenes, city_scenarios, planners, tmp_path_factory) -> dict:
    return simulate(city_scenes, city_scenarios, planners, tmp_path_factory.mktemp("one"), config=DETERMINISM,
                    workers=1)


def test_runs_are_deterministic_and_the_same_on_one_and_two_workers(city_scenes, city_scenarios, planners,
                                                                    one_worker, tmp_path):
    again = simulate(city_scenes, city_scenarios, planners, tmp_path / "again", config=DETERMINISM, workers=1)
    two = simulate(city_scenes, city_scenarios, planners, tmp_path / "two", config=DETERMINISM, workers=2)
    assert without_timings(one_worker) == without_timings(again) == without_timings(two)
    assert [p["label"] for p in one_worker["planners"]] == ["expert", "constant-velocity", "idm", "tofg-gat (run)"]
    model_run = one_worker["results"][0]["runs"][3]
    assert model_run["table_iv"]["l2_max_m"] > 0 and len(model_run["replans"]["step"]) == 12
    assert all(b > 0 for b in model_run["replans"]["build_s"])  # the TOFG was rebuilt at every replan


def test_ray_gives_the_same_numbers(city_scenes, city_scenarios, planners, one_worker, tmp_path):
    on_ray = simulate(city_scenes, city_scenarios, planners, tmp_path / "ray", config=DETERMINISM, workers=2,
                      executor="ray")
    assert without_timings(on_ray) == without_timings(one_worker)


def test_the_command_writes_the_table_the_record_and_the_picture(city_scenes, city_scenarios, tmp_path):
    out = tmp_path / "sim"
    result = CliRunner().invoke(app, ["simulate", "--scenes", str(city_scenes), "--scenarios", str(city_scenarios),
                                      "--num", "2", "--duration-s", "4", "--planners", "expert,constant-velocity",
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    table = (out / "simulate.md").read_text(encoding="utf-8")
    assert "## Table IV" in table and "| expert | constant-velocity |" in table and "scenario score" in table
    record = json.loads((out / "simulate.json").read_text(encoding="utf-8"))
    assert len(record["results"]) == 2 and record["config"]["duration_s"] == 4.0
    assert record["summary"]["expert"]["table_iv"]["l2_yaw_sum"] == 0.0
    assert (out / "simulate.png").read_bytes()[:8] == PNG
    assert record["config"]["correction"]["mode"] == "causal" and record["config"]["goal"] == "mission"
    assert {r["goal"]["kind"] for r in record["results"]} == {"mission"}
    assert "auto-correction causal; Table IV's goal: the scene's mission goal" in table
    assert f"CPU rebuild + model inference per replan, s ({record['hardware']})" in table
    bad = CliRunner().invoke(app, ["simulate", "--scenes", str(city_scenes), "--scenarios", str(city_scenarios),
                                   "--planners", "expert,teleport", "--out", str(out)])
    assert bad.exit_code == 2 and "unknown teleport" in bad.output
    bad = CliRunner().invoke(app, ["simulate", "--scenes", str(city_scenes), "--scenarios", str(city_scenarios),
                                   "--correction", "psychic", "--out", str(out)])
    assert bad.exit_code == 2 and "--correction: 'psychic'; choose from causal, oracle, off" in bad.output
    bad = CliRunner().invoke(app, ["simulate", "--scenes", str(city_scenes), "--scenarios", str(city_scenarios),
                                   "--controller", "pid", "--out", str(out)])
    assert bad.exit_code == 2 and "--controller: 'pid'; choose from perfect, lqr" in bad.output
    bad = CliRunner().invoke(app, ["simulate", "--scenes", str(city_scenes), "--scenarios", str(city_scenarios),
                                   "--plan-rollout", "spline", "--out", str(out)])
    assert bad.exit_code == 2 and "--plan-rollout: 'spline'; choose from none, bicycle" in bad.output
    bad = CliRunner().invoke(app, ["simulate", "--scenes", str(city_scenes), "--scenarios", str(city_scenarios),
                                   "--plan-rollout", "bicycle", "--replan-s", "0.1", "--out", str(out)])
    assert bad.exit_code == 2 and "--plan-rollout: SimulationConfig: plan_rollout 'bicycle' needs replan_s" in bad.output
    alias = CliRunner().invoke(app, ["simulate", "--scenes", str(city_scenes), "--scenarios", str(city_scenarios),
                                     "--num", "1", "--duration-s", "2", "--planners", "expert", "--no-correction",
                                     "--goal", "end-of-drive", "--controller", "lqr", "--out", str(tmp_path / "alias")])
    assert alias.exit_code == 0, alias.output
    record = json.loads((tmp_path / "alias" / "simulate.json").read_text(encoding="utf-8"))
    assert record["config"]["correction"]["mode"] == "off" and record["results"][0]["goal"]["kind"] == "end-of-drive"
    assert record["config"]["controller"] == "lqr" and record["config"]["tracker"]["horizon_steps"] == 10
    assert "nuPlan's LQR tracker and kinematic bicycle" in (tmp_path / "alias" / "simulate.md").read_text(encoding="utf-8")
    assert "perfect tracking" in table
