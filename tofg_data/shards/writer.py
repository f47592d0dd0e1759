"""Write one shard file: samples in, one zstd frame each, header + offsets index in front."""

from __future__ import annotations

import hashlib
import tempfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np

from tofg_data.atomic_files import atomic_output
from tofg_data.shards.format import (HEADER_SIZE, INDEX_DTYPE, INDEX_ENTRY_SIZE, MAX_SAMPLES, ZSTD_DEFAULT_LEVEL,
                                     compressor, encode_sample, pack_header)

_SPOOL_BYTES = 64 << 20  # frames stay in memory up to this, then spill to an unnamed file beside the shard
_COPY_CHUNK = 8 << 20


@dataclass(frozen=True)
class ShardInfo:
    """What the manifest records of a written shard. ``file`` is the file's name (no folder):
    the caller makes the manifest's path relative to the shard set's root."""

    file: str
    samples: int
    bytes: int
    sha256: str


class ShardWriter:
    """Writes ``path`` atomically (temporary name, fsync, rename): readers see no file or the
    whole shard. Use as a context manager; leaving it by an exception writes nothing. The same
    samples in the same order give the same bytes."""

    def __init__(self, path: Path, *, zstd_level: int = ZSTD_DEFAULT_LEVEL) -> None:
        self.path = Path(path)
        self._cctx = compressor(zstd_level)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._frames = tempfile.SpooledTemporaryFile(max_size=_SPOOL_BYTES, dir=self.path.parent)
        self._offsets: list[int] = []  # relative to the first frame
        self._sizes: list[int] = []
        self._crcs: list[int] = []
        self._frame_bytes = 0
        self._info: ShardInfo | None = None

    @property
    def samples(self) -> int:
        """Samples added so far."""
        return len(self._offsets)

    @property
    def nbytes(self) -> int:
        """Size the shard file would have if closed now (to roll shards at a size target)."""
        return HEADER_SIZE + INDEX_ENTRY_SIZE * self.samples + self._frame_bytes

    def add(self, sample: Mapping[str, np.ndarray]) -> None:
        """Append one sample (tensor name -> array, stored in the mapping's order). Raises
        ``ValueError``/``TypeError`` naming the shard, the sample index and the tensor."""
        if self._frames.closed:
            raise ValueError(f"{self.path}: writer is closed")
        if self.samples >= MAX_SAMPLES:
            raise ValueError(f"{self.path}: a shard holds at most {MAX_SAMPLES} samples")
        try:
            payload = encode_sample(sample)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{self.path}: sample {self.samples}: {exc}") from None
        frame = self._cctx.compress(payload)
        self._offsets.append(self._frame_bytes)
        self._sizes.append(len(payload))
        self._crcs.append(zlib.crc32(frame))
        self._frames.write(frame)
        self._frame_bytes += len(frame)

    def close(self) -> ShardInfo:
        """Write the shard (header, index, frames), sync and rename it into place; return what
        the manifest needs. Closing again returns the same ``ShardInfo``."""
        if self._info is not None:
            return self._info
        if self._frames.closed:
            raise ValueError(f"{self.path}: writer was aborted")
        n = self.samples
        index = np.empty(n, dtype=INDEX_DTYPE)
        index["offset"] = np.asarray(self._offsets, dtype=np.uint64) + (HEADER_SIZE + INDEX_ENTRY_SIZE * n)
        index["size"] = self._sizes
        index["crc32"] = self._crcs
        head = pack_header(index, self.nbytes)
        digest = hashlib.sha256(head)
        try:
            with atomic_output(self.path) as tmp, open(tmp, "wb") as out:
                out.write(head)
                self._frames.seek(0)
                while chunk := self._frames.read(_COPY_CHUNK):
                    digest.update(chunk)
                    out.write(chunk)
        finally:
            self._frames.close()
        self._info = ShardInfo(self.path.name, n, self.nbytes, digest.hexdigest())
        return self._info

    def abort(self) -> None:
        """Drop what was added; no file is written (an earlier file at ``path`` stays)."""
        self._frames.close()

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
