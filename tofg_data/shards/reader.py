"""Read one local shard file: random access through the offsets index, or a sequential stream
that reads the file in large chunks."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from types import TracebackType

import numpy as np

from tofg_data.shards.format import (HEADER_SIZE, INDEX_ENTRY_SIZE, ShardFormatError, check_index, decode_frame,
                                     open_regular, parse_header)

# what a caller may run on each decoded sample (e.g. check and materialise it); a ValueError it
# raises is re-raised as a ShardFormatError naming the shard and the sample
Transform = Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]

# sequential iteration reads this much (or one whole larger frame) at a time: large enough for few
# syscalls, small enough that the chunk is still in L2 cache when its frames are decompressed (8 MiB
# measured ~5% slower)
READ_CHUNK = 1 << 20


class ShardReader:
    """A shard opened for reading. Opening checks the header and the whole offsets index
    (crc32, sizes against the file and the limits); each sample's frame is checked (crc32,
    declared size) when it is read. ``check_frames=False`` skips the frames' crc32 (about 7% of
    decode time), for a file whose sha256 was just verified as a whole (``ShardSet`` does so);
    every other check stays. Reads use ``os.pread`` (no shared file position), so one reader
    serves several threads, and forked DataLoader workers may inherit it."""

    def __init__(self, path: Path, *, check_frames: bool = True) -> None:
        self.path = Path(path)
        self._check_frames = check_frames
        self._where = str(self.path)
        self._fd = open_regular(self.path)
        try:
            self._size = os.fstat(self._fd).st_size
            head = self._pread(0, min(HEADER_SIZE, self._size))
            header = parse_header(head, file_size=self._size, where=self._where)
            index_bytes = self._pread(HEADER_SIZE, header.samples * INDEX_ENTRY_SIZE)
            index = check_index(header, head, index_bytes, file_size=self._size, where=self._where)
        except BaseException:
            os.close(self._fd)
            self._fd = -1
            raise
        self._offsets = index["offset"].astype(np.int64)
        self._ends = np.append(self._offsets[1:], self._size)
        self._sizes = index["size"].astype(np.int64)
        self._crcs = index["crc32"].astype(np.int64)

    @property
    def nbytes(self) -> int:
        """Size of the file in bytes."""
        return self._size

    def __len__(self) -> int:
        return len(self._offsets)

    def _pread(self, offset: int, n: int) -> bytes:
        if self._fd < 0:
            raise ValueError(f"{self._where}: reader is closed")
        data = os.pread(self._fd, n, offset)
        if len(data) != n:  # the file shrank after it was opened
            raise ShardFormatError(self._where, f"file ends at byte {offset + len(data)}, expected {offset + n} "
                                                "(truncated while open)")
        return data

    def _preadinto(self, view: memoryview, offset: int) -> None:
        if self._fd < 0:
            raise ValueError(f"{self._where}: reader is closed")
        got = os.preadv(self._fd, [view], offset)
        if got != len(view):
            raise ShardFormatError(self._where, f"file ends at byte {offset + got}, expected {offset + len(view)} "
                                                "(truncated while open)")

    def _decode(self, i: int, frame: bytes | memoryview, transform: Transform | None = None) -> dict[str, np.ndarray]:
        crc32 = int(self._crcs[i]) if self._check_frames else None
        sample = decode_frame(frame, size=int(self._sizes[i]), crc32=crc32, where=self._where, sample=i)
        if transform is None:
            return sample
        try:
            return transform(sample)
        except ShardFormatError:
            raise
        except ValueError as exc:  # the sample's tensors are well formed but not what the caller reads
            raise ShardFormatError(self._where, str(exc), i) from None

    def read(self, i: int, transform: Transform | None = None) -> dict[str, np.ndarray]:
        """Sample ``i`` (negative counts from the end) as a dict of arrays in stored order, passed
        through ``transform`` if given (its ValueErrors become ``ShardFormatError``s naming the
        shard and sample)."""
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"{self._where}: sample {i} out of range (the shard holds {n})")
        i %= n
        start, end = int(self._offsets[i]), int(self._ends[i])
        return self._decode(i, self._pread(start, end - start), transform)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        """Sample ``i`` (negative counts from the end) as a dict of arrays in stored order."""
        return self.read(i)

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        """Every sample in order (``stream``)."""
        return self.stream()

    def stream(self, transform: Transform | None = None) -> Iterator[dict[str, np.ndarray]]:
        """Every sample in order, each through ``transform`` as in ``read``, reading the file
        ``READ_CHUNK`` bytes (or one larger frame) at a time into one reused buffer (no allocation
        per read, and the bytes stay in cache)."""
        buf = bytearray(min(READ_CHUNK, self._size))
        view = memoryview(buf)
        chunk_start, chunk_end = 0, 0
        for i in range(len(self)):
            start, end = int(self._offsets[i]), int(self._ends[i])
            if end > chunk_end:
                if end - start > len(buf):
                    buf = bytearray(end - start)
                    view = memoryview(buf)
                chunk_start, chunk_end = start, min(start + len(buf), self._size)
                self._preadinto(view[:chunk_end - chunk_start], chunk_start)
            yield self._decode(i, view[start - chunk_start:end - chunk_start], transform)

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> ShardReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_fd", -1) >= 0:
            os.close(self._fd)
