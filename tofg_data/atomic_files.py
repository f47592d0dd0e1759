"""Write a file so that readers see the old one or the whole new one, never part of one, even
across a crash: write a temporary name beside it, fsync, rename, fsync the folder."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def fsync_path(path: Path) -> None:
    """fsync a file or a folder (a rename survives a crash only once its folder is synced)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_output(path: Path) -> Iterator[Path]:
    """Yield a temporary path to write ``path``'s content to; on success it is synced and
    renamed over ``path``; on any error it is removed and ``path`` is left as it was (an
    ``OSError`` that names no file, such as a full disk's, is raised naming ``path``). The folder
    is created if needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.unlink(missing_ok=True)
    try:
        yield tmp
        fsync_path(tmp)
        os.replace(tmp, path)
    except OSError as error:
        tmp.unlink(missing_ok=True)
        if error.filename is None and error.errno is not None:  # a full disk says ENOSPC, not which file
            raise OSError(error.errno, error.strerror, str(path)) from None
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_path(path.parent)


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def finite_json(value: object) -> object:
    """``value`` with every NaN or infinite float as None: JSON has neither (Python would write the
    literal ``NaN`` that other readers refuse), and None compares equal to itself."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    return value


def json_text(value: object, **options: Any) -> str:
    """``json.dumps`` of ``finite_json(value)`` with ``allow_nan=False``: the JSON text every file
    of this project is written as (``options``: json.dumps's indent, sort_keys, ...)."""
    return json.dumps(finite_json(value), allow_nan=False, **options)
