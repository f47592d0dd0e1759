"""The JSON round trip every model config shares: checkpoints and ``--model-config`` carry
configs as plain dicts, so ``from_dict`` reads what someone else may have written and checks
every value's type before the config's own ``__post_init__`` checks its meaning."""

from __future__ import annotations

import math
import types
import typing
from typing import Any, ClassVar, TypeVar

from tofg_data.configs import field_values, to_plain_dict

C = TypeVar("C", bound="ModelConfig")

# No model setting is meaningfully larger in magnitude (radii in m, scales, weights, widths and
# depths): 2^30; a bigger one is a mistake or an attack on memory, refused before anything is sized
# by it. Widths within it are bounded further by the parameter count (checkpoint.MAX_PARAMETERS),
# depths by size.MAX_DEPTH.
MAX_MAGNITUDE = float(1 << 30)
# the most entries of a tuple setting (channels per group, scales, stages)
MAX_ENTRIES = 64


class ModelConfig:
    """Mixin for a frozen config dataclass: ``to_dict`` (tuples become lists) and ``from_dict``
    (unknown keys refused naming ``LABEL``, lists back to tuples, missing keys take the defaults,
    every value of its declared type, numbers finite and at most ``MAX_MAGNITUDE``)."""

    LABEL: ClassVar[str] = "model"

    def to_dict(self) -> dict[str, Any]:
        return to_plain_dict(self)

    @classmethod
    def from_dict(cls: type[C], data: dict[str, Any]) -> C:
        if not isinstance(data, dict):
            raise ValueError(f"a {cls.LABEL} config is a JSON object of settings, not a {type(data).__name__}")
        values = field_values(cls, data, unknown=f"unknown {cls.LABEL} config keys")
        hints = typing.get_type_hints(cls)
        for key, value in values.items():
            if not _fits(value, hints[key]):
                raise ValueError(f"{cls.__name__}.{key} must be {_describe(hints[key])}, got {value!r}")
        return cls(**values)


def _fits(value: object, hint: object) -> bool:
    """Whether a value read from JSON is of the declared type (an int is a float; a bool is
    neither), finite and within the magnitude and length bounds."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return any(_fits(value, option) for option in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if typing.get_origin(hint) is tuple:
        item = typing.get_args(hint)[0]
        return isinstance(value, tuple) and len(value) <= MAX_ENTRIES and all(_fits(v, item) for v in value)
    if hint is bool or hint is str:
        return isinstance(value, hint)
    if hint is int or hint is float:
        number = isinstance(value, int) if hint is int else isinstance(value, (int, float))
        return number and not isinstance(value, bool) and math.isfinite(value) and abs(value) <= MAX_MAGNITUDE
    return True  # a setting of another type checks itself in __post_init__


def _describe(hint: object) -> str:
    """The declared type in words, for the error message."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return " or ".join(_describe(option) for option in typing.get_args(hint))
    if hint is type(None):
        return "null"
    if typing.get_origin(hint) is tuple:
        return f"a list of at most {MAX_ENTRIES} entries, each {_describe(typing.get_args(hint)[0])}"
    return {bool: "true or false", str: "a string", int: "an int of magnitude at most 2^30",
            float: "a finite number of magnitude at most 2^30"}.get(hint, str(hint))
