"""One closed-loop scenario's fixed part: the log and map it runs on, the simulation's time points
(lidar frames), the expert's drive and the replayed agents at them.

The simulation clock runs on the log's lidar frames: step k is the frame nearest to
``t_start + k * step_s``. Replanning then anchors the TOFG at a lidar frame exactly, as ``build``
does, and the replayed agents are the log's boxes at that frame, not interpolations of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from tofg_data.scenes.drivable_area import DrivableArea
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.errors import SampleError
from tofg_data.tofg.geometry import expand_ranges
from tofg_data.tofg.occupants import history_frames
from tofg_model.simulation.config import SimulationConfig
from tofg_model.simulation.maps import MapStore
from tofg_model.simulation.nuplan_metrics.trace import AgentTrace, EgoTrace

# the most a simulation step's lidar frame may be off its ideal time (nuPlan's lidar runs at 20 Hz)
FRAME_TOLERANCE_S = 0.05
# what reading a scenario's world raises when the scenario cannot run (it is reported, never dropped)
WORLD_ERRORS = (SampleError, KeyError, ValueError, OSError, pl.exceptions.PolarsError)


@dataclass(frozen=True, eq=False)
class ScenarioWorld:
    """``frames`` (S + 1,): the lidar frame of each simulation step, the first the scenario's anchor."""

    name: str  # "<log>@<anchor token>"
    log: SceneLog
    lanes: SceneMap
    drivable: DrivableArea
    frames: np.ndarray
    route: np.ndarray  # roadblock ids of the scenario's route (empty if none)
    mission_goal: np.ndarray  # (3,) x, y, yaw (rear axle) of the scene's goal pose; NaN if it has none

    @property
    def time_s(self) -> np.ndarray:
        """(S + 1,) seconds since the start, of each step's frame."""
        t = self.log.frame_timestamp_us[self.frames]
        return (t - t[0]) / 1e6

    @property
    def expert(self) -> EgoTrace:
        """The logged ego at the simulation's steps (rear axle)."""
        f = self.frames
        return EgoTrace(time_s=self.time_s, x=self.log.ego_x[f], y=self.log.ego_y[f], yaw=self.log.ego_yaw[f])

    def goal(self, kind: str) -> tuple[np.ndarray, str]:
        """(3,) x, y, yaw (rear axle) of the goal Table IV measures against, and which goal it is.
        ``kind`` "mission": the scene's mission goal (the scenes table's goal_x, goal_y, goal_yaw,
        the goal the planners are given); "end-of-drive": the expert's state at the end of the drive.
        A scene without a mission goal falls back to the end of the drive, and says so."""
        if kind == "mission" and np.all(np.isfinite(self.mission_goal)):
            return self.mission_goal, "mission"
        f = self.frames[-1]
        end = np.array([self.log.ego_x[f], self.log.ego_y[f], self.log.ego_yaw[f]])
        return end, "end-of-drive" if kind == "end-of-drive" else "end-of-drive (the scene has no mission goal)"

    @property
    def agents(self) -> AgentTrace:
        """Every logged box (all categories) at the simulation's steps: non-reactive agents."""
        log = self.log
        rows, counts = box_rows(log, self.frames)
        return AgentTrace(start=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), track=log.box_track[rows],
                          category=log.track_category[log.box_track[rows]], x=log.box_x[rows], y=log.box_y[rows],
                          yaw=log.box_yaw[rows], vx=log.box_vx[rows], vy=log.box_vy[rows],
                          length=log.box_length[rows], width=log.box_width[rows])


def scenario_name(row: dict) -> str:
    """How records name a scenario row: ``<log>@<anchor token>``."""
    return f"{row['log']}@{row['anchor_token']}"


def box_rows(log: SceneLog, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows of the boxes of ``frames``, frame after frame, and how many each frame has."""
    counts = log.box_start[frames + 1] - log.box_start[frames]
    return expand_ranges(log.box_start[frames], counts), counts


def simulation_frames(log: SceneLog, anchor_frame: int, config: SimulationConfig) -> np.ndarray:
    """The lidar frame of each step: nearest to the ideal time; SampleError if the log ends first
    or has a gap."""
    t = log.frame_timestamp_us
    wanted = t[anchor_frame] + np.round(np.arange(config.steps + 1) * config.step_s * 1e6).astype(np.int64)
    if wanted[-1] > t[-1] + FRAME_TOLERANCE_S * 1e6:
        raise SampleError(f"log {log.log}: {config.duration_s:g} s from the anchor runs past the log's end "
                          f"({(t[-1] - t[anchor_frame]) / 1e6:.1f} s left)")
    k = np.clip(np.searchsorted(t, wanted), 1, len(t) - 1)
    k = k - ((wanted - t[k - 1]) <= (t[k] - wanted))
    if np.any(np.abs(t[k] - wanted) > FRAME_TOLERANCE_S * 1e6) or np.any(np.diff(k) <= 0):
        raise SampleError(f"log {log.log}: no lidar frame within {FRAME_TOLERANCE_S * 1e3:.0f} ms of every "
                          f"{config.step_s:g} s step (a gap in the log)")
    return k


def scene_goals(scenes: Path, location: str, log: str) -> np.ndarray:
    """(N, 3) the goal pose (x, y, yaw; NaN where none) of each scene of a log, in the order of
    ``SceneLog.scene_route`` (the scenes table's own row order, as SceneLog.read takes it)."""
    path = Path(scenes) / "scenes" / f"location={location}" / f"log={log}" / "part-0.parquet"
    table = pl.read_parquet(path, columns=["goal_x", "goal_y", "goal_yaw"])
    return table.to_numpy().astype(np.float64)  # NULL (no goal pose) reads as NaN


def load_world(row: dict, log: SceneLog, lanes: SceneMap, drivable: DrivableArea,
               tofg: TofgConfig, config: SimulationConfig, goals: np.ndarray | None = None) -> ScenarioWorld:
    """The world of one scenario row (``log``, ``anchor_token``); SampleError if it cannot run
    (no full history before the anchor, or the log ends within the duration). ``goals``: the log's
    ``scene_goals``; the anchor's scene gives the mission goal (NaN without them)."""
    anchor = log.frame_of_token(row["anchor_token"])
    history_frames(log, anchor, tofg)  # raises if the history is not in the log
    frames = simulation_frames(log, anchor, config)
    scene = log.frame_scene[anchor]
    route = log.scene_route[scene] if scene >= 0 else np.zeros(0, dtype=np.int64)
    goal = goals[scene] if goals is not None and scene >= 0 else np.full(3, np.nan)
    return ScenarioWorld(name=scenario_name(row), log=log, lanes=lanes, drivable=drivable, frames=frames,
                         route=route, mission_goal=goal)


def read_world(scenes: Path, row: dict, maps: MapStore, tofg: TofgConfig, config: SimulationConfig) -> ScenarioWorld:
    """``load_world`` of a scenario row, with its log and goals read from ``scenes`` and its lanes and
    drivable area from ``maps``; one of ``WORLD_ERRORS`` if the scenario cannot run."""
    log = SceneLog.read(scenes, row["location"], row["log"])
    return load_world(row, log, maps.lanes(row["location"]), maps.drivable(row["location"]), tofg, config,
                      scene_goals(scenes, row["location"], row["log"]))
