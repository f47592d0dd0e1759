"""What identifies a source file's content, so a rerun can skip what is already ingested."""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass
from pathlib import Path

@dataclass(frozen=True)
class Fingerprint:
    size: int
    mtime_ns: int
    sha256: str  # of the whole content, hex (SHA-256: hardware-accelerated, ~2x blake2b here)

    def same_content(self, other: Fingerprint) -> bool:
        return self.size == other.size and self.sha256 == other.sha256

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> Fingerprint:
        return cls(int(data["size"]), int(data["mtime_ns"]), str(data["sha256"]))

    @property
    def text(self) -> str:
        return f"sha256:{self.sha256}:{self.size}"


def fingerprint(path: Path, known: Fingerprint | None = None) -> Fingerprint:
    """Size, mtime and content hash of ``path``; if size and mtime equal ``known``'s, the file
    is taken as unchanged and not read again (hashing hundreds of GB on every rerun would be
    the slowest part of a no-op)."""
    st = os.stat(path)
    if known is not None and known.size == st.st_size and known.mtime_ns == st.st_mtime_ns:
        return known
    with open(path, "rb") as f:
        digest = hashlib.file_digest(f, "sha256").hexdigest()
    return Fingerprint(st.st_size, st.st_mtime_ns, digest)
