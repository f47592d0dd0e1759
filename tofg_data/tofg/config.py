"""The one configuration of a TOFG build (docs/TOFG_SPEC.md): every number of the representation, typed,
hashable, and stamped on every shard by its hash."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from tofg_data.configs import config_hash, field_values, to_plain_dict


def _bounded(default: object, low: float, high: float, *, low_open: bool = False) -> object:
    """A field whose valid values are ``[low, high]`` (``(low, high]`` when ``low_open``), kept in
    the field's metadata, where ``__post_init__`` and the tests read them."""
    return field(default=default, metadata={"range": (low, high, low_open)})


@dataclass(frozen=True)
class TofgConfig:
    """Defaults are docs/TOFG_SPEC.md's (the ``paper`` preset).

    A config comes from files other people send (a manifest, a checkpoint, ``--config``), and the
    sizes of what is built follow from it (nodes per metre of lane, frames, steps), so every
    number is bounded where it is declared: finite, of its type, in its range. The ranges are far
    wider than any useful setting and keep a static map of a city within a few times the paper
    preset's size (a segment of 1e-9 m asked simulate for 173 TiB)."""

    # nodes (docs/TOFG_SPEC.md §3)
    segment_length_m: float = _bounded(0.3, 0.05, 50.0)
    map_radius_m: float = _bounded(50.0, 0.0, 2000.0, low_open=True)
    default_lane_width_m: float = _bounded(3.5, 0.0, 50.0, low_open=True)  # where no lane polygon covers a midpoint
    # time (docs/TOFG_SPEC.md §1)
    history_frames: int = _bounded(5, 2, 100)  # current frame included
    history_s: float = _bounded(1.5, 0.0, 60.0, low_open=True)
    future_steps: int = _bounded(12, 1, 200)
    future_step_s: float = _bounded(0.5, 0.0, 10.0, low_open=True)
    # a history time's nearest lidar frame must be this close (20 Hz + jitter); below the history step
    frame_tolerance_s: float = _bounded(0.05, 0.0, 60.0)
    # occupancy (docs/TOFG_SPEC.md §4)
    occupant_categories: tuple[str, ...] = ("vehicle", "bicycle")
    overlap_area_m2: float = _bounded(1e-6, 0.0, 1.0)  # positive-area overlap (docs/TOFG_SPEC.md §10.5); below 1
    # edges (docs/TOFG_SPEC.md §6)
    num_scales: int = _bounded(4, 1, 4)
    lateral_edges: bool = True  # off for the paper-exact ablation
    lateral_width_factor: float = _bounded(1.5, 0.0, 10.0, low_open=True)
    interaction_radius_m: float = _bounded(100.0, 0.0, 2000.0, low_open=True)
    # baseline inputs (docs/TOFG_SPEC.md §8) [added]: agents within this radius of the ego at t0 in some history
    # frame; lane graph resampled at a LaneGCN-like resolution
    agent_radius_m: float = _bounded(50.0, 0.0, 2000.0, low_open=True)
    lane_graph_segment_length_m: float = _bounded(2.0, 0.1, 100.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if "range" in f.metadata:
                _check_range(f.name, value, f.type == "int", *f.metadata["range"])
        if not isinstance(self.lateral_edges, bool):
            raise ValueError(f"TofgConfig.lateral_edges must be true or false, got {self.lateral_edges!r}")
        categories = self.occupant_categories
        if (not isinstance(categories, (tuple, list)) or not categories
                or not all(isinstance(c, str) and c for c in categories)):
            raise ValueError(f"TofgConfig.occupant_categories must be a non-empty list of category names, "
                             f"got {categories!r}")
        if not self.overlap_area_m2 < 1 or not self.frame_tolerance_s < self.history_step_s:
            raise ValueError("TofgConfig: overlap_area_m2 in [0, 1) m^2, frame_tolerance_s below the history step")
        object.__setattr__(self, "occupant_categories", tuple(sorted(set(categories))))

    @property
    def history_step_s(self) -> float:
        return self.history_s / (self.history_frames - 1)

    def to_dict(self) -> dict:
        """Plain JSON-ready values (tuples become lists)."""
        return to_plain_dict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TofgConfig:
        """The inverse of ``to_dict``; unknown keys are refused, missing keys take the defaults.
        ``ValueError`` for anything else than a JSON object of valid fields (it may come from a file
        someone sent)."""
        if not isinstance(data, dict):
            raise ValueError(f"a TOFG config is a JSON object of fields, not a {type(data).__name__}")
        return cls(**field_values(cls, data, unknown="unknown TOFG config keys"))

    def config_hash(self) -> str:
        """sha256 of the canonical JSON (``tofg_data.configs.config_hash``)."""
        return config_hash(self.to_dict())


def _check_range(name: str, value: object, integer: bool, low: float, high: float, low_open: bool) -> None:
    """``ValueError`` naming the field unless ``value`` is a finite number (an int where ``integer``;
    never a bool) in the field's range."""
    kind = "an int" if integer else "a number"
    interval = f"{'(' if low_open else '['}{low:g}, {high:g}]"
    number = isinstance(value, int) if integer else isinstance(value, (int, float))
    if (not number or isinstance(value, bool) or not math.isfinite(value)
            or not (low < value if low_open else low <= value) or not value <= high):
        raise ValueError(f"TofgConfig.{name} must be {kind} in {interval}, got {value!r}")


PRESETS: dict[str, TofgConfig] = {
    "paper": TofgConfig(),
    # laptops and CI: ~10x fewer nodes
    "fast": TofgConfig(segment_length_m=1.0, map_radius_m=40.0, agent_radius_m=40.0),
}


def preset(name: str, **overrides: object) -> TofgConfig:
    """A named preset, optionally with fields replaced."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return replace(PRESETS[name], **overrides)


def load_config(path: Path) -> TofgConfig:
    """A config from a JSON file of TofgConfig fields (missing ones take the paper defaults)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read a TOFG config: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a TOFG config is a JSON object of fields")
    try:
        return TofgConfig.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None
