"""Output folders that a command writes files of its own naming into (a run's ``best.pt``, a shard
set's ``manifest.json``, a world's ``maps/``): the command writes into a folder only when it made
it, so that it never replaces or deletes a file someone else put there.

A folder is made by us when it holds ``MARKER``, which ``claim_folder`` writes when it creates the
folder or finds it empty; a folder that holds anything else and no marker is refused before
anything is written. Only a marked folder is ever removed (``remove_owned_folder``). The marker
is a statement of intent, not a lock: whoever can write the folder can write the marker too."""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

from tofg_data.atomic_files import json_text

MARKER = ".tofg-output"


class ForeignFolderError(FileExistsError):
    """An output folder that holds files we did not write (no ``MARKER``)."""

    def __init__(self, path: Path, action: str) -> None:
        super().__init__(errno.EEXIST, f"holds files tofg did not create (no {MARKER} marker), so it will not "
                                       f"{action} them; choose a new or empty folder", str(path))


def owned(path: Path) -> bool:
    """Whether ``path`` is a folder that we made (it holds ``MARKER``)."""
    return (Path(path) / MARKER).is_file()


def claim_folder(path: Path, command: str) -> Path:
    """Make ``path`` an output folder of ``command``: create it (and its parents) or take it if it
    is empty, and mark it; a folder we marked before is ours already. A folder that holds
    anything and no marker is refused (``ForeignFolderError``), as is a file (``FileExistsError``),
    before anything is written. Several processes may claim one folder at once."""
    path = Path(path)
    if path.is_dir() and not owned(path) and any(path.iterdir()):
        raise ForeignFolderError(path, "write over or delete")
    path.mkdir(parents=True, exist_ok=True)
    try:
        # exclusive and not atomic: a concurrent claimer sees the marker's name at once, never a temporary file
        fd = os.open(path / MARKER, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        return path
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(json_text({"created_by": "tofg", "command": command}) + "\n")
    return path


def remove_owned_folder(path: Path) -> None:
    """Delete the folder ``path`` and everything in it, only if we made it (``ForeignFolderError``
    otherwise, and nothing is deleted); a missing folder is nothing to do."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return
    if path.is_symlink() or not owned(path):  # a link is not ours to follow: rmtree would empty its target
        raise ForeignFolderError(path, "delete")
    shutil.rmtree(path)
