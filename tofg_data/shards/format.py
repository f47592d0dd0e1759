"""The shard file format, byte for byte (README.md specifies it): constants and limits, the
header and offsets index, the per-sample tensor record, and the zstd frame around it.

Every size read from a file is checked against the file's size and the limits below before
anything is allocated for it; every failure is a ``ShardFormatError`` naming the shard and,
where there is one, the sample index.
"""

from __future__ import annotations

import errno
import math
import os
import stat
import struct
import threading
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import zstandard

def open_regular(path: str | os.PathLike) -> int:
    """A read-only descriptor of ``path``, refused (``OSError`` naming it) unless it is a regular file
    (a link is followed): opened without blocking, so a FIFO cannot hang the open, and checked
    before anything is read, so a device such as ``/dev/zero`` is never read."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = "a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else \
                "a folder" if stat.S_ISDIR(mode) else "a socket or other special file"
            raise OSError(errno.EINVAL, f"not a regular file ({kind}); only regular files are read", str(path))
        os.set_blocking(fd, True)  # no effect on a regular file's reads; restored for whoever reads it
    except BaseException:
        os.close(fd)
        raise
    return fd


MAGIC = b"TOFGSHRD"
FORMAT_VERSION = 1

HEADER_SIZE = 32  # magic 8, version u32, crc32 u32, sample count u64, file size u64
INDEX_ENTRY_SIZE = 16  # frame offset u64, decoded size u32, frame crc32 u32
_HEADER = struct.Struct("<8sIIQQ")
INDEX_DTYPE = np.dtype([("offset", "<u8"), ("size", "<u4"), ("crc32", "<u4")])

MAX_NAME_LEN = 64
MAX_NDIM = 8
MAX_TENSORS = 1024
MAX_SAMPLE_BYTES = 1 << 28  # decoded size of one sample (256 MiB)
MAX_SAMPLES = 1 << 24  # per shard: keeps the index under 256 MiB
# A zstd block yields at most 128 KiB and costs at least 4 bytes (3 header + 1 RLE byte), so no
# frame of n bytes decodes to more than 32768 n: a decoded size above that is a lie, refused
# before its buffer is allocated.
ZSTD_MAX_RATIO = 1 << 15
ZSTD_DEFAULT_LEVEL = 3
ZSTD_LEVELS = range(1, 23)

_SAMPLE_HEAD = struct.Struct("<II")  # tensor count, reserved (0)
_TENSOR_HEAD = struct.Struct("<BBBB")  # name length, dtype code, ndim, reserved (0)
_ZEROS = bytes(8)
_SHAPES = [struct.Struct(f"<{k}Q") for k in range(9)]  # shape of an ndim-k tensor
# tensor heads already validated, keyed by their bytes (head, name and the name's padding); samples
# repeat the same few, so after the first sample a head costs one dict lookup
_HEADS: dict[bytes, tuple[str, np.dtype, struct.Struct, bool]] = {}
_MAX_CACHED_HEADS = 4096

# dtype code -> little-endian dtype; codes are part of the format, never renumber them
DTYPES: dict[int, np.dtype] = {
    1: np.dtype("|b1"), 2: np.dtype("|i1"), 3: np.dtype("|u1"), 4: np.dtype("<i2"), 5: np.dtype("<u2"),
    6: np.dtype("<i4"), 7: np.dtype("<u4"), 8: np.dtype("<i8"), 9: np.dtype("<u8"), 10: np.dtype("<f2"),
    11: np.dtype("<f4"), 12: np.dtype("<f8"),
}
_CODES: dict[tuple[str, int], int] = {(dt.kind, dt.itemsize): code for code, dt in DTYPES.items()}


class ShardFormatError(ValueError):
    """A shard or manifest that breaks the format: the message names the file, the sample index
    (when the problem is inside one sample) and what is wrong."""

    def __init__(self, path: str, reason: str, sample: int | None = None) -> None:
        self.path = str(path)
        self.reason = reason
        self.sample = sample
        where = self.path if sample is None else f"{self.path}: sample {sample}"
        super().__init__(f"{where}: {reason}")

    def __reduce__(self):  # rebuilt from its fields when it crosses a process boundary
        return type(self), (self.path, self.reason, self.sample)


def _align8(n: int) -> int:
    return (n + 7) & ~7


def _is_name(name: object) -> bool:
    return isinstance(name, str) and 0 < len(name) <= MAX_NAME_LEN and name.isascii() and name.isidentifier()


def encode_sample(sample: Mapping[str, np.ndarray]) -> bytes:
    """The uncompressed record of one sample: its tensors in the mapping's order, each as
    name, dtype code, shape and raw little-endian C-order bytes, 8-byte aligned. Raises
    ``ValueError`` (or ``TypeError``) naming the tensor that cannot be stored."""
    if len(sample) > MAX_TENSORS:
        raise ValueError(f"{len(sample)} tensors in one sample; at most {MAX_TENSORS}")
    parts: list[bytes | memoryview] = [_SAMPLE_HEAD.pack(len(sample), 0)]
    size = _SAMPLE_HEAD.size
    for name, value in sample.items():
        if not _is_name(name):
            raise ValueError(f"tensor name {name!r}: not an ASCII identifier of 1 to {MAX_NAME_LEN} characters")
        if not isinstance(value, np.ndarray):
            raise TypeError(f"tensor {name!r}: a numpy array is required, got {type(value).__name__}")
        code = _CODES.get((value.dtype.kind, value.dtype.itemsize)) if value.dtype.fields is None else None
        if code is None:
            raise ValueError(f"tensor {name!r}: dtype {value.dtype} is not storable (bool, int8-64, uint8-64, "
                             "float16/32/64)")
        if value.ndim > MAX_NDIM:
            raise ValueError(f"tensor {name!r}: {value.ndim} dimensions; at most {MAX_NDIM}")
        data = np.ascontiguousarray(value, dtype=DTYPES[code]).reshape(-1).view(np.uint8)
        head = _TENSOR_HEAD.pack(len(name), code, value.ndim, 0) + name.encode("ascii")
        shape_at = _align8(size + len(head))
        end = shape_at + 8 * value.ndim + data.nbytes
        parts += [head, _ZEROS[: shape_at - size - len(head)], struct.pack(f"<{value.ndim}Q", *value.shape),
                  memoryview(data), _ZEROS[: _align8(end) - end]]
        size = _align8(end)
    if size > MAX_SAMPLE_BYTES:
        raise ValueError(f"sample is {size} bytes encoded; at most {MAX_SAMPLE_BYTES}")
    return b"".join(parts)


def _check_head(mv: memoryview, pos: int, n: int, t: int,
                fail: Callable[[str], ShardFormatError]) -> tuple[str, np.dtype, struct.Struct, bool]:
    """Validate the head of tensor ``t`` at ``pos``: (name, dtype, the Struct of its shape, whether
    bool)."""
    name_len, code, ndim, reserved = _TENSOR_HEAD.unpack_from(mv, pos)
    if not 0 < name_len <= MAX_NAME_LEN:
        raise fail(f"tensor {t}: name length {name_len}; must be 1 to {MAX_NAME_LEN}")
    dtype = DTYPES.get(code)
    if dtype is None:
        raise fail(f"tensor {t}: unknown dtype code {code}")
    if ndim > MAX_NDIM:
        raise fail(f"tensor {t}: ndim {ndim}; at most {MAX_NDIM}")
    if reserved:
        raise fail(f"tensor {t}: reserved byte is {reserved}, not 0")
    name_end = pos + _TENSOR_HEAD.size + name_len
    shape_at = (name_end + 7) & ~7
    if shape_at + 8 * ndim > n:
        raise fail(f"tensor {t}: record ends at byte {n} inside the name or shape")
    raw_name = mv[pos + _TENSOR_HEAD.size:name_end].tobytes()
    name = raw_name.decode("latin-1")
    if not _is_name(name):
        raise fail(f"tensor {t}: name {raw_name!r} is not an ASCII identifier")
    if any(mv[name_end:shape_at]):
        raise fail(f"tensor {t} ({name!r}): padding after the name is not zero")
    return name, dtype, _SHAPES[ndim], code == 1


def decode_sample(data: bytes | bytearray | memoryview, *, where: str,
                  sample: int | None = None) -> dict[str, np.ndarray]:
    """Parse one uncompressed sample record (``encode_sample``'s output) into a dict of arrays in
    stored order: little-endian, C-contiguous, writable views over one buffer (``data`` itself
    if it is a writable buffer, else one copy of it). Every field is checked against the bytes
    that remain, so nothing is allocated for a lying shape. ``where`` and ``sample`` name the
    record in errors (``ShardFormatError``)."""
    view = memoryview(data)
    buf = data if not view.readonly else bytearray(view)
    mv = memoryview(buf).cast("B")
    n = len(mv)

    def fail(reason: str) -> ShardFormatError:
        return ShardFormatError(where, reason, sample)

    if n < _SAMPLE_HEAD.size:
        raise fail(f"record is {n} bytes, shorter than its {_SAMPLE_HEAD.size}-byte head")
    count, reserved = _SAMPLE_HEAD.unpack_from(mv, 0)
    if reserved:
        raise fail(f"reserved field of the record head is {reserved}, not 0")
    if count > MAX_TENSORS:
        raise fail(f"record claims {count} tensors; at most {MAX_TENSORS}")
    out: dict[str, np.ndarray] = {}
    pos = _SAMPLE_HEAD.size
    # this loop runs once per tensor of every sample read: a cached head and memoryview slices
    # keep it to about 2 us per tensor, half of it the np.ndarray itself
    for t in range(count):
        if pos + _TENSOR_HEAD.size > n:
            raise fail(f"tensor {t}: record ends at byte {n} inside the tensor head")
        shape_at = (pos + _TENSOR_HEAD.size + mv[pos] + 7) & ~7  # mv[pos]: the name length
        key = mv[pos:shape_at].tobytes()
        head = _HEADS.get(key)
        if head is None:  # first sight of this head: validate it whole, then remember it
            head = _check_head(mv, pos, n, t, fail)
            if len(_HEADS) < _MAX_CACHED_HEADS:
                _HEADS[key] = head
        name, dtype, shape_of, is_bool = head
        try:
            shape = shape_of.unpack_from(mv, shape_at)
        except struct.error:
            raise fail(f"tensor {t}: record ends at byte {n} inside the name or shape") from None
        data_at = shape_at + shape_of.size
        count_items = math.prod(shape)
        # a non-empty tensor bounds every dimension by the bytes left; an empty one is checked alone
        if not count_items and shape and max(shape) > MAX_SAMPLE_BYTES:
            raise fail(f"tensor {t} ({name!r}): absurd shape {shape}")
        end = data_at + count_items * dtype.itemsize
        if end > n:
            raise fail(f"tensor {t} ({name!r}): shape {shape} of {dtype.name} needs {end - data_at} bytes, "
                       f"only {n - data_at} left in the record")
        pos = (end + 7) & ~7
        # a slice cut short by the end of the record differs from the zeros too
        if pos != end and mv[end:pos] != _ZEROS[:pos - end]:
            raise fail(f"tensor {t} ({name!r}): padding after the data is missing or not zero")
        if name in out:
            raise fail(f"tensor {t}: name {name!r} appears twice")
        # bools must be 0 or 1: what remains of their bytes once those two are deleted
        if is_bool and mv[data_at:end].tobytes().translate(None, b"\x00\x01"):
            raise fail(f"tensor {t} ({name!r}): bool values other than 0 and 1")
        out[name] = np.ndarray(shape, dtype, buffer=mv, offset=data_at)
    if pos != n:
        raise fail(f"{n - pos} bytes after the last tensor")
    return out


def compressor(level: int = ZSTD_DEFAULT_LEVEL) -> zstandard.ZstdCompressor:
    """The one zstd configuration shards are written with: the content size in every frame
    header (readers bound the output by it), no zstd checksum or dictionary id (the index
    holds a crc32 per frame, the manifest a sha256 per shard), single-threaded (so the bytes
    depend only on the input and the level)."""
    if level not in ZSTD_LEVELS:
        raise ValueError(f"zstd level {level}: must be {ZSTD_LEVELS.start} to {ZSTD_LEVELS.stop - 1}")
    return zstandard.ZstdCompressor(level=level, write_content_size=True, write_checksum=False,
                                    write_dict_id=False, threads=0)


_local = threading.local()


def _decompressor() -> zstandard.ZstdDecompressor:
    # a decompression context is not thread-safe, and making one costs ~15 us: one per thread
    dctx = getattr(_local, "dctx", None)
    if dctx is None:
        dctx = _local.dctx = zstandard.ZstdDecompressor()
    return dctx


def decode_frame(frame: bytes | memoryview, *, size: int, crc32: int | None, where: str,
                 sample: int) -> dict[str, np.ndarray]:
    """Check one stored frame against its index entry (``crc32``, unless None; decoded ``size``
    in the zstd frame header), decompress it straight into one buffer of exactly ``size`` bytes,
    and parse it. ``size`` must already be bounded (``check_index`` does)."""
    def fail(reason: str) -> ShardFormatError:
        return ShardFormatError(where, reason, sample)

    if crc32 is not None and (actual := zlib.crc32(frame)) != crc32:
        raise fail(f"frame checksum mismatch (index says crc32 {crc32:08x}, data has {actual:08x}): corrupt")
    try:
        params = zstandard.get_frame_parameters(frame)
    except zstandard.ZstdError as exc:
        raise fail(f"not a zstd frame ({exc})") from None
    if params.content_size != size:
        raise fail(f"zstd frame declares {params.content_size} decoded bytes, the index {size}")
    if params.dict_id:
        raise fail(f"zstd frame needs dictionary {params.dict_id}; shards use none")
    # uninitialised (np.empty, not a zero-filled bytearray): every byte is written by the decoder
    buf = np.empty(size, dtype=np.uint8)
    view = memoryview(buf)
    got = 0
    try:
        with _decompressor().stream_reader(frame) as reader:
            while got < size and (k := reader.readinto(view[got:])):
                got += k
            trailing = reader.read(1)  # finishes the frame: zstd refuses extra or missing data here
    except zstandard.ZstdError as exc:
        raise fail(f"zstd frame does not decode ({exc})") from None
    if got != size or trailing:
        raise fail(f"zstd frame decodes to {'fewer' if got < size else 'more'} than the {size} bytes it declares")
    return decode_sample(buf, where=where, sample=sample)


@dataclass(frozen=True)
class Header:
    """The fixed 32 bytes at the start of a shard."""

    samples: int
    file_size: int
    crc32: int  # of bytes [16, 32 + 16 * samples): the rest of the header and the index


def pack_header(index: np.ndarray, file_size: int) -> bytes:
    """Header + index bytes for frames described by ``index`` (``INDEX_DTYPE``, absolute offsets)."""
    body = struct.pack("<QQ", len(index), file_size) + index.astype(INDEX_DTYPE, copy=False).tobytes()
    return MAGIC + struct.pack("<II", FORMAT_VERSION, zlib.crc32(body)) + body


def parse_header(head: bytes, *, file_size: int, where: str) -> Header:
    """Check the first ``HEADER_SIZE`` bytes (``head``, as many as the file has) of a shard whose
    real size is ``file_size``: magic, version, and a sample count whose index fits the file."""
    if len(head) < HEADER_SIZE:
        raise ShardFormatError(where, f"file is {file_size} bytes, shorter than the {HEADER_SIZE}-byte header")
    magic, version, crc, samples, declared = _HEADER.unpack_from(head)
    if magic != MAGIC:
        raise ShardFormatError(where, f"not a TOFG shard (magic {magic!r}, expected {MAGIC!r})")
    if version != FORMAT_VERSION:
        raise ShardFormatError(where, f"format version {version} is not supported (this reader reads {FORMAT_VERSION})")
    if samples > MAX_SAMPLES or HEADER_SIZE + samples * (INDEX_ENTRY_SIZE + 1) > file_size:
        raise ShardFormatError(where, f"header claims {samples} samples, more than a {file_size}-byte file can hold "
                                      "(truncated or corrupt)")
    return Header(samples, declared, crc)


def check_index(header: Header, head: bytes, index_bytes: bytes, *, file_size: int, where: str) -> np.ndarray:
    """Check the index against the header's crc32, the file size and the limits; return it as
    an ``INDEX_DTYPE`` array. Frame i spans [offset[i], offset[i+1]) (the last one, up to the
    end of the file)."""
    if len(index_bytes) != header.samples * INDEX_ENTRY_SIZE:
        raise ShardFormatError(where, f"file ends inside the offsets index ({len(index_bytes)} of "
                                      f"{header.samples * INDEX_ENTRY_SIZE} bytes)")
    actual = zlib.crc32(index_bytes, zlib.crc32(head[16:HEADER_SIZE]))
    if actual != header.crc32:
        raise ShardFormatError(where, f"header/index checksum mismatch (stored crc32 {header.crc32:08x}, "
                                      f"computed {actual:08x}): corrupt")
    if header.file_size != file_size:
        raise ShardFormatError(where, f"header says the file is {header.file_size} bytes, it is {file_size} "
                                      f"({'truncated' if file_size < header.file_size else 'extra bytes at the end'})")
    index = np.frombuffer(index_bytes, dtype=INDEX_DTYPE)
    data_start = HEADER_SIZE + header.samples * INDEX_ENTRY_SIZE
    if header.samples == 0:
        if file_size != data_start:
            raise ShardFormatError(where, f"no samples, but {file_size - data_start} bytes after the header")
        return index
    offsets = index["offset"].astype(np.int64)  # < file_size <= 2**63 once checked below
    if int(index["offset"][0]) != data_start:
        raise ShardFormatError(where, f"first frame at byte {int(index['offset'][0])}, expected {data_start}", 0)
    ends = np.append(offsets[1:], file_size)
    bad = np.flatnonzero((index["offset"] >= file_size) | (ends <= offsets))
    if bad.size:
        i = int(bad[0])
        raise ShardFormatError(where, f"frame offsets out of order or past the end of the file "
                                      f"({int(index['offset'][i])}..{int(ends[i])})", i)
    sizes = index["size"].astype(np.int64)
    bad = np.flatnonzero((sizes < _SAMPLE_HEAD.size) | (sizes > MAX_SAMPLE_BYTES)
                         | (sizes > (ends - offsets) * ZSTD_MAX_RATIO))
    if bad.size:
        i = int(bad[0])
        raise ShardFormatError(where, f"decoded size {int(sizes[i])} is impossible for a {int(ends[i] - offsets[i])}-"
                                      f"byte frame (limit {MAX_SAMPLE_BYTES})", i)
    return index
