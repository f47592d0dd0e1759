"""``synth.json``: what `tofg-data synth` made a world from (generator, code version, every setting
and the seed), written at the world's root, beside ``maps/`` and ``nuplan-v1.1/``. Ingest records
it with each of the world's logs, so that a shard set's card can say its data is synthetic and how
to make it again. Real nuPlan folders have no such file."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from tofg_data.atomic_files import json_text, write_text_atomic
from tofg_data.version import code_version

WORLD_RECORD = "synth.json"
GENERATOR = "tofg-data synth"
# a log DB lies at <world>/nuplan-v1.1/splits/<split>/<log>.db
_LEVELS_ABOVE_A_LOG = 4


def write_world_record(root: Path, config: Any) -> Path:
    """Write ``root/synth.json`` for a world made from the dataclass ``config``."""
    record = {"generator": GENERATOR, "code_version": code_version(), "config": asdict(config)}
    path = Path(root) / WORLD_RECORD
    write_text_atomic(path, json_text(record, indent=1, sort_keys=True) + "\n")
    return path


def world_record_of(db_path: Path) -> dict[str, Any] | None:
    """The ``synth.json`` of the world a log DB belongs to (found in the folder the synthetic
    layout puts it in), or None for a log that no generator record accompanies."""
    folder = Path(db_path).resolve().parent
    for _ in range(_LEVELS_ABOVE_A_LOG - 1):
        folder = folder.parent
    path = folder / WORLD_RECORD
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return record if isinstance(record, dict) and record.get("generator") == GENERATOR else None
