"""What every frozen config dataclass shares (the TOFG config, the model configs, the training
settings): its JSON round trip, a plain dict of its fields and back, and the hash of a config
as stored in manifests, checkpoints and static-map caches: sha256 of its canonical JSON."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import asdict, fields
from typing import Any


def canonical_json(value: Any) -> str:
    """The one JSON text of ``value`` that hashes are taken over: sorted keys, no spaces, ASCII."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def config_hash(config: Mapping[str, Any]) -> str:
    """sha256 (hex) of the config's canonical JSON: equal configs, equal hashes, across runs and machines."""
    return hashlib.sha256(canonical_json(config).encode("ascii")).hexdigest()


def to_plain_dict(config: Any) -> dict[str, Any]:
    """A config dataclass's fields as JSON-ready values (a tuple field becomes a list)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}


def field_values(cls: type, data: Mapping[str, Any], *, unknown: str) -> dict[str, Any]:
    """The inverse of ``to_plain_dict`` up to building ``cls``: ``data``'s values with lists back to
    tuples; a key that is not a field of ``cls`` is a ``ValueError`` "``unknown``: key, ..." (the
    dict may come from a file someone sent)."""
    extra = sorted(set(data) - {f.name for f in fields(cls)})
    if extra:
        raise ValueError(f"{unknown}: {', '.join(extra)}")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
