"""A trained checkpoint as a planner: at every replan its inputs are rebuilt from the simulated log
by ``build_tofg``, with the TOFG configuration the model was trained on and the static map of
``build`` (the TOFG itself only for a model that reads it: ``TOFG_READERS``), then the model
predicts 12 poses (0.5 s apart). With ``rollout="bicycle"`` it hands over those poses as the tracker
and bicycle would drive them from the ego's current state (``tracking.bicycle_plan``)."""

from __future__ import annotations

import time
from pathlib import Path

import torch

from tofg_data.tofg.build import build_tofg
from tofg_model.checkpoint import model_from_checkpoint, read_checkpoint
from tofg_model.data.batch import collate
from tofg_model.models import TOFG_READERS
from tofg_model.models.kinematic import FUTURE_STEP_S
from tofg_model.simulation.config import SimulationConfig, TrackerConfig
from tofg_model.simulation.plan import Plan, plan_from_ego_frame
from tofg_model.simulation.planners.base import PlannerInput, PlanTiming
from tofg_model.simulation.maps import MapStore
from tofg_model.simulation.tracking import VehicleState, bicycle_plan


class ModelPlanner:
    """``name``: how tables label it (default: the model's name and the checkpoint's folder);
    ``rollout``: SimulationConfig.plan_rollout, with ``tracker`` the settings it drives by."""

    corrected = True

    def __init__(self, checkpoint: Path, maps: MapStore, name: str | None = None, rollout: str = "none",
                 tracker: TrackerConfig = TrackerConfig()) -> None:
        saved = read_checkpoint(checkpoint)
        self.model = model_from_checkpoint(saved).eval()
        self.model_name = saved.model_name
        self.tofg = saved.tofg_config
        self.maps = maps
        self.name = name or f"{self.model_name} ({Path(checkpoint).parent.name})"
        self.rollout, self.tracker = rollout, tracker

    @classmethod
    def driven_as(cls, checkpoint: Path, maps: MapStore, config: SimulationConfig) -> ModelPlanner:
        """The checkpoint as ``config``'s closed loop drives it (its plan roll-out and tracker): what
        ``simulate`` and ``dagger`` both drive."""
        return cls(checkpoint, maps, rollout=config.plan_rollout, tracker=config.tracker)

    def prepare(self, location: str) -> None:
        self.maps.static(location, self.tofg)

    def plan(self, state: PlannerInput) -> tuple[Plan, PlanTiming]:
        start = time.perf_counter()
        static = self.maps.static(state.log.location, self.tofg)
        sample = build_tofg(static, state.log, state.frame, self.tofg, kind="closed-loop", with_future=False,
                            with_graph=self.model_name in TOFG_READERS)
        batch = collate([sample])
        built = time.perf_counter()
        with torch.inference_mode():
            poses = self.model(batch)[0].double().numpy()
        plan = plan_from_ego_frame(poses, FUTURE_STEP_S, *state.ego_pose)
        if self.rollout == "bicycle":  # from the pose and the speed along the heading, the wheels straight
            x, y, yaw = state.ego_pose
            plan = bicycle_plan(plan, VehicleState(x=x, y=y, yaw=yaw, speed_mps=max(state.ego_velocity[0], 0.0)),
                                self.tracker)
        return plan, PlanTiming(build_s=built - start, inference_s=time.perf_counter() - built)
