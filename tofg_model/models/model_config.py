"""The JSON round trip every model config shares: checkpoints and ``--model-config`` carry
configs as plain dicts."""

from __future__ import annotations

from dataclasses import asdict, fields
from typing import Any, ClassVar, TypeVar

C = TypeVar("C", bound="ModelConfig")


class ModelConfig:
    """Mixin for a frozen config dataclass: ``to_dict`` (tuples become lists) and ``from_dict``
    (unknown keys refused naming ``LABEL``, lists back to tuples, missing keys take the defaults)."""

    LABEL: ClassVar[str] = "model"

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls: type[C], data: dict[str, Any]) -> C:
        unknown = sorted(set(data) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"unknown {cls.LABEL} config keys: {', '.join(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
