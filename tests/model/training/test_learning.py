"""Tests of learning, not of speed: every model, at tiny widths and in its default (residual) form,
fits a batch of eight real samples to well below constant velocity within a bounded number of
steps, under the training loop's own objective, clipping and warm-up."""

from __future__ import annotations

import pytest
import torch

from tofg_model.data.batch import collate
from tofg_model.metrics import trajectory_errors
from tofg_model.models import MODELS, build_model
from tofg_model.training.objective import TrainingObjective
from tofg_model.training.schedule import learning_rate
from tests.model.conftest import TINY_CONFIGS

STEPS = 150
# TOFG-GAT learns slowest per step: at 150 steps its ADE was 0.21-0.53 of constant velocity's over
# seeds 0-2 and both edge kernels (float rounding alone moves it that much), at 250 steps 0.06-0.24
STEPS_OF = {"tofg-gat": 250}
TARGET = 0.5  # of constant velocity's ADE and FDE on the same batch


@pytest.mark.parametrize("name", sorted(MODELS))
def test_eight_samples_are_fit_well_below_constant_velocity(eight_samples, name):
    batch = collate(eight_samples)
    floor = trajectory_errors(build_model("constant-velocity")(batch), batch.target)
    torch.manual_seed(0)
    model = build_model(name, TINY_CONFIGS[name])
    objective = TrainingObjective(model, heading_weight=1.0)
    optimiser = torch.optim.Adam(model.parameters())
    steps = STEPS_OF.get(name, STEPS)
    for step in range(steps):
        for group in optimiser.param_groups:
            group["lr"] = learning_rate(3e-3, "constant", 10, step, steps)
        loss = objective(batch)
        optimiser.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        optimiser.step()
    model.eval()
    with torch.no_grad():
        errors = trajectory_errors(model(batch), batch.target)
    for metric in ("ade", "fde"):
        assert errors[metric].mean() < TARGET * floor[metric].mean(), (metric, errors[metric].mean().item(),
                                                                       floor[metric].mean().item())
