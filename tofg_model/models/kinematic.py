"""The ego's state at t0 and kinematic extrapolations of it: the trivial predictors a reviewer tries
first (``reference.py``) and the prior every learned model predicts a correction to (``prior.py``).

Everything is in each sample's ego frame at t0 (docs/TOFG_SPEC.md §2): the ego's rear axle is at
the origin heading along +x, so its yaw at t0 is 0, and velocities are (vx, vy) in that frame.
"""

from __future__ import annotations

import torch
from torch import Tensor

from tofg_data.tofg.sample import FEATURE
from tofg_model.data.batch import TofgBatch, first_rows
from tofg_model.metrics import wrap_angle

# the time grid of docs/TOFG_SPEC.md §1 (the same at every preset): 5 history frames over 1.5 s, 12 steps of 0.5 s
HISTORY_STEP_S = 1.5 / 4
FUTURE_STEP_S = 0.5
_X, _YAW, _VEL = slice(0, 2), 2, slice(3, 5)  # agent_history columns (AGENT_FEATURES)


def ego_state(batch: TofgBatch, history_step_s: float = HISTORY_STEP_S) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """From the ego's ``agent_history`` at t0: position (B, 2), yaw (B,), velocity (B, 2) and yaw
    rate (B,), the wrapped yaw difference of the last two frames over ``history_step_s`` (0 where
    either frame is unobserved)."""
    rows = first_rows(batch.agent_batch, batch.num_samples)  # the ego is each sample's first agent
    ego = batch.agent_history.index_select(0, rows)  # (B, T, 7)
    valid = batch.agent_valid.index_select(0, rows)
    now = ego[:, -1]
    both = valid[:, -1] & valid[:, -2]
    yaw_rate = torch.where(both, wrap_angle(ego[:, -1, _YAW] - ego[:, -2, _YAW]) / history_step_s,
                           torch.zeros_like(now[:, _YAW]))
    return now[:, _X], now[:, _YAW], now[:, _VEL], yaw_rate


def tofg_ego_velocity(batch: TofgBatch) -> Tensor:
    """The ego's velocity (B, 2) read from the TOFG alone: minus the backward flow of its nodes at
    the current frame (docs/TOFG_SPEC.md §4), averaged over them; 0 for a sample without any."""
    flow = batch.x.index_select(0, batch.ego_nodes)[:, [FEATURE["flow_vx"], FEATURE["flow_vy"]]]
    summed = flow.new_zeros((batch.num_samples, 2)).index_add(0, batch.ego_batch, -flow)
    counts = torch.bincount(batch.ego_batch, minlength=batch.num_samples).clamp(min=1)
    return summed / counts[:, None].to(flow.dtype)


def future_times(steps: int, step_s: float, like: Tensor) -> Tensor:
    """(steps,) times of the future steps, ``step_s, 2 step_s, ...``, seconds."""
    return torch.arange(1, steps + 1, dtype=like.dtype, device=like.device) * step_s


def constant_velocity(xy: Tensor, yaw: Tensor, velocity: Tensor, steps: int = 12,
                      step_s: float = FUTURE_STEP_S) -> Tensor:
    """(B, steps, 3): the position moving at ``velocity`` (B, 2), the heading held at ``yaw`` (B,)."""
    t = future_times(steps, step_s, xy)
    positions = xy[:, None, :] + velocity[:, None, :] * t[None, :, None]
    return torch.cat([positions, yaw[:, None, None].expand(-1, steps, 1)], -1)


def constant_turn_rate(xy: Tensor, yaw: Tensor, velocity: Tensor, yaw_rate: Tensor, steps: int = 12,
                       step_s: float = FUTURE_STEP_S) -> Tensor:
    """(B, steps, 3): constant speed and turn rate (CTRV). The velocity vector turns at ``yaw_rate``
    (rad/s) and so does the heading; where the rate is 0 this is ``constant_velocity``."""
    t = future_times(steps, step_s, xy)[None, :]  # (1, steps)
    speed = torch.linalg.vector_norm(velocity, dim=-1)[:, None]
    course = torch.atan2(velocity[:, 1], velocity[:, 0])[:, None]
    w = yaw_rate[:, None]
    turning = w.abs() > 1e-6
    safe_w = torch.where(turning, w, torch.ones_like(w))
    # the closed-form integral of speed * (cos, sin)(course + w t); its limit at w = 0 is speed * t
    dx = torch.where(turning, speed / safe_w * (torch.sin(course + safe_w * t) - torch.sin(course)),
                     speed * t * torch.cos(course))
    dy = torch.where(turning, speed / safe_w * (torch.cos(course) - torch.cos(course + safe_w * t)),
                     speed * t * torch.sin(course))
    heading = wrap_angle(yaw[:, None] + w * t)
    return torch.stack([xy[:, None, 0] + dx, xy[:, None, 1] + dy, heading], -1)
