"""The valid range of every numeric training setting. Not part of training's own modules: every
command that loads a checkpoint checks the settings it records against these
(``tofg_model/checkpoint.py``), and the shared checkpoint reader imports nothing of training."""

from __future__ import annotations

import math

# The valid range, both ends included, of each numeric training setting: TrainConfig checks its
# values against them (a resumed run's come from a checkpoint, someone else's file), and the flags
# of train and compare declare them, so NaN, infinities and absurd values never reach a run.
# Wider than any useful run; lr is > 0 (1e-12) and at most 10, where Adam only diverges.
SETTING_RANGES: dict[str, dict[str, float]] = {
    "epochs": {"min": 1, "max": 100_000},
    "lr": {"min": 1e-12, "max": 10.0},
    "batch_size": {"min": 1, "max": 65_536},
    "seed": {"min": 0, "max": 2**32 - 1},
    "heading_weight": {"min": 0.0, "max": 1e6},
    "warmup_steps": {"min": 0, "max": 10**9},
    "grad_clip_norm": {"min": 0.0, "max": 1e6},
    "workers": {"min": 0, "max": 1024},
    "buffer_size": {"min": 1, "max": 10**7},
    "patience": {"min": 0, "max": 100_000},
}


def out_of_range(name: str, value: float) -> str | None:
    """Why ``value`` is not a valid ``name`` (a key of ``SETTING_RANGES``), or None if it is."""
    bounds = SETTING_RANGES[name]
    if math.isfinite(value) and bounds["min"] <= value <= bounds["max"]:
        return None
    return f"is {value!r}; it must be in [{bounds['min']:g}, {bounds['max']:g}]"
