"""The one configuration of a TOFG build (docs/TOFG_SPEC.md): every number of the representation, typed,
hashable, and stamped on every shard by its hash."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path


@dataclass(frozen=True)
class TofgConfig:
    """Defaults are docs/TOFG_SPEC.md's (the ``paper`` preset)."""

    # nodes (docs/TOFG_SPEC.md §3)
    segment_length_m: float = 0.3
    map_radius_m: float = 50.0
    default_lane_width_m: float = 3.5  # where no lane polygon covers a segment's midpoint
    # time (docs/TOFG_SPEC.md §1)
    history_frames: int = 5  # current frame included
    history_s: float = 1.5
    future_steps: int = 12
    future_step_s: float = 0.5
    frame_tolerance_s: float = 0.05  # a history time's nearest lidar frame must be this close (20 Hz + jitter)
    # occupancy (docs/TOFG_SPEC.md §4)
    occupant_categories: tuple[str, ...] = ("vehicle", "bicycle")
    overlap_area_m2: float = 1e-6  # positive-area overlap (docs/TOFG_SPEC.md §10.5)
    # edges (docs/TOFG_SPEC.md §6)
    num_scales: int = 4
    lateral_edges: bool = True  # off for the paper-exact ablation
    lateral_width_factor: float = 1.5
    interaction_radius_m: float = 100.0
    # baseline inputs (docs/TOFG_SPEC.md §8) [added]: agents within this radius of the ego at t0 in some history
    # frame; lane graph resampled at a LaneGCN-like resolution
    agent_radius_m: float = 50.0
    lane_graph_segment_length_m: float = 2.0

    def __post_init__(self) -> None:
        positive = ("segment_length_m", "map_radius_m", "default_lane_width_m", "history_s", "future_step_s",
                    "lateral_width_factor", "interaction_radius_m", "agent_radius_m", "lane_graph_segment_length_m")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"TofgConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.history_frames < 2 or self.future_steps < 1 or not 1 <= self.num_scales <= 4:
            raise ValueError("TofgConfig needs history_frames >= 2, future_steps >= 1, 1 <= num_scales <= 4")
        if not 0 <= self.overlap_area_m2 < 1 or not 0 <= self.frame_tolerance_s < self.history_step_s:
            raise ValueError("TofgConfig: overlap_area_m2 in [0, 1) m^2, frame_tolerance_s below the history step")
        object.__setattr__(self, "occupant_categories", tuple(sorted(set(self.occupant_categories))))

    @property
    def history_step_s(self) -> float:
        return self.history_s / (self.history_frames - 1)

    def to_dict(self) -> dict:
        """Plain JSON-ready values (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> TofgConfig:
        """The inverse of ``to_dict``; unknown keys are refused, missing keys take the defaults."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown TOFG config keys: {', '.join(unknown)}")
        values = {k: tuple(v) if k == "occupant_categories" else v for k, v in data.items()}
        return cls(**values)

    def config_hash(self) -> str:
        """sha256 of the canonical JSON: equal configs, equal hashes, across runs and machines."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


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
