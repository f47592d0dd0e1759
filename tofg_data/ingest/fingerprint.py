"""What identifies a source file's content, so a rerun can skip what is already ingested."""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass
from pathlib import Path

_CHUNK = 1 << 20


@dataclass(frozen=True)
class Fingerprint:
    size: int
    mtime_ns: int
    blake2b: str  # of the whole content, 128-bit hex

    def same_content(self, other: Fingerprint) -> bool:
        return self.size == other.size and self.blake2b == other.blake2b

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> Fingerprint:
        return cls(int(data["size"]), int(data["mtime_ns"]), str(data["blake2b"]))

    @property
    def text(self) -> str:
        return f"blake2b-128:{self.blake2b}:{self.size}"


def fingerprint(path: Path, known: Fingerprint | None = None) -> Fingerprint:
    """Size, mtime and content hash of ``path``; if size and mtime equal ``known``'s, the file
    is taken as unchanged and not read again (hashing hundreds of GB on every rerun would be
    the slowest part of a no-op)."""
    st = os.stat(path)
    if known is not None and known.size == st.st_size and known.mtime_ns == st.st_mtime_ns:
        return known
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return Fingerprint(st.st_size, st.st_mtime_ns, h.hexdigest())
