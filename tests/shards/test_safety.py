"""Bad input is refused with a ShardFormatError naming the shard (and sample) and the problem,
before any large allocation: flipped bytes, truncation, lying length fields, absurd records,
escaping manifest paths; plus hypothesis fuzzing of shards and records."""

from __future__ import annotations

import struct
import tempfile
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.shards import reseal, write_set
from tofg_data.shards import ShardFormatError, ShardReader, ShardSet, ShardWriter, decode_sample, encode_sample
from tofg_data.shards.format import (HEADER_SIZE, INDEX_DTYPE, INDEX_ENTRY_SIZE, MAX_SAMPLE_BYTES, compressor,
                                     pack_header)


def incompressible(i: int) -> dict[str, np.ndarray]:
    """Random content, so each decoded sample is about as large as its frame: the memory bound
    below (the file's size) then holds for valid reads too."""
    rng = np.random.default_rng(100 + i)
    return {"a": rng.integers(0, 256, 300, dtype=np.uint8), "b": rng.standard_normal((4, 10)),
            "c": rng.random(17) < 0.5, "d": np.array(i, dtype=np.int32)}


def valid_shard() -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        with ShardWriter(Path(tmp) / "v.tofg") as w:
            for i in range(3):
                w.add(incompressible(i))
        return (Path(tmp) / "v.tofg").read_bytes()


VALID = valid_shard()
FIRST_FRAME = HEADER_SIZE + 3 * INDEX_ENTRY_SIZE
INDEX = np.frombuffer(VALID, dtype=INDEX_DTYPE, count=3, offset=HEADER_SIZE)


def read_all(path: Path) -> None:
    with ShardReader(path) as r:
        for i in range(len(r)):
            r[i]
        for _ in r:
            pass


def refused(path: Path, data: bytes) -> ShardFormatError:
    path.write_bytes(data)
    with pytest.raises(ShardFormatError) as info:
        read_all(path)
    assert str(info.value).startswith(f"{path}: ")
    return info.value


def shard_of_frames(path: Path, frames: list[bytes], sizes: list[int]) -> Path:
    """A shard whose header and index are valid (crc32s right) around arbitrary frames."""
    import zlib

    index = np.zeros(len(frames), dtype=INDEX_DTYPE)
    index["offset"] = HEADER_SIZE + INDEX_ENTRY_SIZE * len(frames) + np.cumsum([0] + [len(f) for f in frames[:-1]])
    index["size"] = sizes
    index["crc32"] = [zlib.crc32(f) for f in frames]
    size = HEADER_SIZE + INDEX_ENTRY_SIZE * len(frames) + sum(map(len, frames))
    path.write_bytes(pack_header(index, size) + b"".join(frames))
    return path


def shard_of_records(path: Path, records: list[bytes]) -> Path:
    return shard_of_frames(path, [compressor().compress(r) for r in records], [len(r) for r in records])


def patched(offset: int, fmt: str, value: int, *, seal: bool = True) -> bytes:
    data = bytearray(VALID)
    struct.pack_into(fmt, data, offset, value)
    return reseal(bytes(data)) if seal else bytes(data)


@pytest.mark.parametrize(("offset", "xor", "message"), [
    (0, 0xFF, "not a TOFG shard (magic b'\\xabOFGSHRD', expected b'TOFGSHRD')"),
    (8, 0xFF, "format version 254 is not supported (this reader reads 1)"),
    (12, 0x01, "header/index checksum mismatch (stored crc32 "),
    (16, 0x01, "header/index checksum mismatch"),  # the sample count, 3 -> 2
    (16, 0xFF, "header claims 252 samples, more than a"),
    (24, 0x01, "header/index checksum mismatch"),  # the file size
    (HEADER_SIZE + INDEX_ENTRY_SIZE + 8, 0x10, "header/index checksum mismatch"),  # sample 1's decoded size
])
def test_flipped_byte_in_header_or_index_refused_on_open(tmp_path, offset, xor, message):
    data = bytearray(VALID)
    data[offset] ^= xor
    assert message in str(refused(tmp_path / "s.tofg", bytes(data)))


def test_flipped_byte_in_a_frame_refused_naming_the_sample(tmp_path):
    data = bytearray(VALID)
    data[int(INDEX["offset"][1]) + 30] ^= 0x01
    path = tmp_path / "s.tofg"
    error = refused(path, bytes(data))
    assert error.sample == 1 and str(error).startswith(f"{path}: sample 1: frame checksum mismatch (index says crc32 ")
    with ShardReader(path) as r:
        assert int(r[0]["d"]) == 0 and int(r[2]["d"]) == 2


def test_without_frame_checks_a_flip_is_a_format_error_or_wrong_values_never_a_crash(tmp_path):
    # check_frames=False is for files whose sha256 was verified: then nothing but garbage data can come through
    path = tmp_path / "s.tofg"
    start, end = int(INDEX["offset"][1]), int(INDEX["offset"][2])
    outcomes = set()
    for position in range(start, end):
        data = bytearray(VALID)
        data[position] ^= 0x01
        path.write_bytes(data)
        with ShardReader(path, check_frames=False) as r:
            try:
                got = r[1]
                want = incompressible(1)
                same = list(got) == list(want) and all(got[k].tobytes() == v.tobytes() for k, v in want.items())
                outcomes.add("same" if same else "wrong values")
            except ShardFormatError as exc:
                assert str(exc).startswith(f"{path}: sample 1: ") and "checksum" not in exc.reason
                outcomes.add("refused")
            assert int(r[0]["d"]) == 0 and int(r[2]["d"]) == 2
    assert {"wrong values", "refused"} <= outcomes


@pytest.mark.parametrize(("size", "message"), [
    (0, "file is 0 bytes, shorter than the 32-byte header"),
    (31, "file is 31 bytes, shorter than the 32-byte header"),
    (HEADER_SIZE + 20, f"header claims 3 samples, more than a {HEADER_SIZE + 20}-byte file can hold (truncated"),
    (FIRST_FRAME, f"header claims 3 samples, more than a {FIRST_FRAME}-byte file can hold"),
    (FIRST_FRAME + 10, f"header says the file is {len(VALID)} bytes, it is {FIRST_FRAME + 10} (truncated)"),
    (len(VALID) - 1, f"header says the file is {len(VALID)} bytes, it is {len(VALID) - 1} (truncated)"),
])
def test_truncated_shard_refused(tmp_path, size, message):
    assert message in str(refused(tmp_path / "s.tofg", VALID[:size]))


def test_extra_bytes_and_truncation_while_open_refused(tmp_path):
    assert "extra bytes at the end" in str(refused(tmp_path / "s.tofg", VALID + b"\0"))
    path = tmp_path / "t.tofg"
    path.write_bytes(VALID)
    with ShardReader(path) as r:
        path.write_bytes(VALID[:int(INDEX["offset"][2]) + 5])
        with pytest.raises(ShardFormatError, match=rf"{path}: file ends at byte \d+, expected {len(VALID)} "
                                                   r"\(truncated while open\)"):
            r[2]


@pytest.mark.parametrize(("offset", "fmt", "value", "message"), [
    (16, "<Q", 1 << 40, "header claims 1099511627776 samples, more than a"),
    (24, "<Q", len(VALID) + 1000, f"header says the file is {len(VALID) + 1000} bytes, it is {len(VALID)} (truncated)"),
    (HEADER_SIZE, "<Q", FIRST_FRAME + 1, f"sample 0: first frame at byte {FIRST_FRAME + 1}, expected {FIRST_FRAME}"),
    (HEADER_SIZE + INDEX_ENTRY_SIZE, "<Q", len(VALID) + 100,
     f"sample 1: frame offsets out of order or past the end of the file ({len(VALID) + 100}.."),
    (HEADER_SIZE + 2 * INDEX_ENTRY_SIZE, "<Q", FIRST_FRAME + 3, "sample 1: frame offsets out of order"),
    (HEADER_SIZE + 8, "<I", MAX_SAMPLE_BYTES + 1, f"sample 0: decoded size {MAX_SAMPLE_BYTES + 1} is impossible"),
    (HEADER_SIZE + 8, "<I", 1 << 27,
     f"sample 0: decoded size {1 << 27} is impossible for a {int(INDEX['offset'][1]) - FIRST_FRAME}-byte frame"),
    (HEADER_SIZE + 8, "<I", 3, "sample 0: decoded size 3 is impossible"),
])
def test_length_fields_past_the_file_or_limits_refused_on_open(tmp_path, offset, fmt, value, message):
    tracemalloc.start()
    try:
        error = refused(tmp_path / "s.tofg", patched(offset, fmt, value))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert message in str(error) and peak < len(VALID) + (64 << 10)


def test_decoded_size_disagreeing_with_the_frame_refused_before_allocation(tmp_path):
    size = int(INDEX["size"][2])
    tracemalloc.start()
    try:
        error = refused(tmp_path / "s.tofg", patched(HEADER_SIZE + 2 * INDEX_ENTRY_SIZE + 8, "<I", size + 8192))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert f"sample 2: zstd frame declares {size} decoded bytes, the index {size + 8192}" in str(error)
    assert peak < len(VALID) + (64 << 10)


def head(count: int, reserved: int = 0) -> bytes:
    return struct.pack("<II", count, reserved)


def tensor(name: bytes, code: int, shape: tuple[int, ...], data: bytes, *, reserved: int = 0,
           pad: bytes = b"") -> bytes:
    """One tensor record, as the format lays it out (``pad`` replaces the zero padding)."""
    start = struct.pack("<BBBB", len(name), code, len(shape), reserved) + name
    start += pad or bytes(-len(start) % 8)
    out = start + struct.pack(f"<{len(shape)}Q", *shape) + data
    return out + bytes(-len(out) % 8)


F4 = 11
ABSURD = [
    (head(1, reserved=5) + tensor(b"a", F4, (), bytes(4)), "reserved field of the record head is 5, not 0"),
    (head(1)[:4], "record is 4 bytes, shorter than its 8-byte head"),
    (head(1_000_000), "record claims 1000000 tensors; at most 1024"),
    (head(2) + tensor(b"a", F4, (), bytes(4)), "tensor 1: record ends at byte 24 inside the tensor head"),
    (head(1) + tensor(b"", F4, (), bytes(4)), "tensor 0: name length 0; must be 1 to 64"),
    (head(1) + tensor(b"n" * 65, F4, (), bytes(4)), "tensor 0: name length 65; must be 1 to 64"),
    (head(1) + tensor(b"n" * 255, F4, (), bytes(4)), "tensor 0: name length 255; must be 1 to 64"),
    (head(1) + tensor(b"a-b", F4, (), bytes(4)), "tensor 0: name b'a-b' is not an ASCII identifier"),
    (head(1) + tensor(b"\xe9", F4, (), bytes(4)), "tensor 0: name b'\\xe9' is not an ASCII identifier"),
    (head(2) + tensor(b"a", F4, (), bytes(4)) * 2, "tensor 1: name 'a' appears twice"),
    (head(1) + tensor(b"a", 99, (), bytes(4)), "tensor 0: unknown dtype code 99"),
    (head(1) + tensor(b"a", F4, (1,) * 9, bytes(4)), "tensor 0: ndim 9; at most 8"),
    (head(1) + tensor(b"a", F4, (), bytes(4), reserved=1), "tensor 0: reserved byte is 1, not 0"),
    (head(1) + tensor(b"a", F4, (), bytes(4), pad=b"\0\0x"), "tensor 0 ('a'): padding after the name is not zero"),
    (head(1) + tensor(b"a", F4, (1 << 40,), bytes(8)),
     "tensor 0 ('a'): shape (1099511627776,) of float32 needs 4398046511104 bytes, only 8 left in the record"),
    (head(1) + tensor(b"a", F4, (1 << 29, 0), b""), "tensor 0 ('a'): absurd shape (536870912, 0)"),
    (head(1) + tensor(b"a", F4, (1000,), bytes(8)),
     "tensor 0 ('a'): shape (1000,) of float32 needs 4000 bytes, only 8 left"),
    (head(1) + tensor(b"a", F4, (3,), bytes(12))[:-4], "padding after the data is missing or not zero"),
    (head(1) + tensor(b"a", F4, (3,), bytes(12))[:-4] + b"\0\0\0x", "padding after the data is missing or not zero"),
    (head(1) + tensor(b"a", F4, (2,), bytes(8)) + bytes(8), "8 bytes after the last tensor"),
    (head(1) + tensor(b"a", 1, (3,), b"\x01\x02\x00"), "tensor 0 ('a'): bool values other than 0 and 1"),
    (head(1) + tensor(b"a", F4, (16, 1 << 20), bytes(8)), "needs 67108864 bytes, only 8 left"),
]


@pytest.mark.parametrize(("record", "message"), ABSURD, ids=[m for _, m in ABSURD])
def test_absurd_records_refused_naming_shard_sample_and_tensor(tmp_path, record, message):
    with pytest.raises(ShardFormatError, match="^rec: sample 4: ") as info:
        decode_sample(record, where="rec", sample=4)
    assert message in str(info.value)
    if len(record) < 8:
        return  # a shard's index refuses it on open already (the next test)
    path = shard_of_records(tmp_path / "s.tofg", [encode_sample({"ok": np.zeros(2)}), record])
    tracemalloc.start()
    try:
        with ShardReader(path) as r, pytest.raises(ShardFormatError) as info:
            r[1]
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert str(info.value).startswith(f"{path}: sample 1: ") and message in str(info.value)
    assert peak < path.stat().st_size + (64 << 10)


def test_heads_already_seen_valid_do_not_skip_the_checks_around_them():
    # the decoder caches validated tensor heads by their bytes: warm it with the heads of the
    # records above, then every one of them must still be refused for what it is
    for warm in (tensor(b"a", F4, (), bytes(4)), tensor(b"a", F4, (3,), bytes(12)), tensor(b"a", F4, (1,), bytes(4)),
                 tensor(b"a", F4, (2,), bytes(8)), tensor(b"a", 1, (3,), b"\x01\x00\x01")):
        decode_sample(head(1) + warm, where="warm")
    for record, message in ABSURD:
        with pytest.raises(ShardFormatError) as info:
            decode_sample(record, where="rec", sample=4)
        assert message in str(info.value)


def test_frames_that_are_not_what_the_index_says_refused(tmp_path):
    record = encode_sample({"a": np.arange(50.0)})
    frame = compressor().compress(record)
    cases = [
        ([b"not a zstd frame at all"], [len(record)], "sample 0: not a zstd frame ("),
        ([zstandard.ZstdCompressor(write_content_size=False).compress(record)], [len(record)],
         f"sample 0: zstd frame declares 18446744073709551615 decoded bytes, the index {len(record)}"),
        ([frame + b"junk"], [len(record)], "sample 0: zstd frame does not decode ("),
        ([frame[:-7]], [len(record)], "sample 0: zstd frame"),
        ([compressor().compress(b"\0" * 7)], [7], "sample 0: decoded size 7 is impossible"),
    ]
    for frames, sizes, message in cases:
        path = shard_of_frames(tmp_path / "f.tofg", frames, sizes)
        with pytest.raises(ShardFormatError) as info:
            read_all(path)
        assert str(info.value).startswith(f"{path}: ") and message in str(info.value), str(info.value)


@pytest.mark.parametrize(("file", "message"), [
    ("../secret.tofg", "'..' would escape the folder"), ("/etc/passwd", "absolute path"),
    ("train/" + "n" * 200, "segment 'nnnn"),
])
def test_manifest_path_escaping_its_folder_refused(tmp_path, file, message):
    root = tmp_path / "set"
    write_set(root, {"train": [1]})
    text = (root / "manifest.json").read_text().replace('"train/shard-00000.tofg"', f'"{file}"')
    (root / "manifest.json").write_text(text)
    with pytest.raises(ShardFormatError) as info:
        ShardSet.open(root, cache_dir=tmp_path / "c")
    assert str(info.value).startswith(f"{root / 'manifest.json'}: shards[0].file ") and message in str(info.value)


def _read_bounded_memory(data: bytes) -> tuple[BaseException | None, int]:
    """Read ``data`` as a shard: (the exception, or None) and the peak traced allocation."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.tofg"
        path.write_bytes(data)
        tracemalloc.start()
        try:
            read_all(path)
            error = None
        except ShardFormatError as exc:  # anything else fails the test
            error = exc
        finally:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
    return error, peak


BOUND = len(VALID) + (64 << 10)  # the file, plus bookkeeping: no allocation a size field asked for


@settings(max_examples=300, deadline=None)
@given(st.integers(0, len(VALID) - 1), st.integers(1, 255))
def test_any_single_flipped_byte_is_refused(position, xor):
    data = bytearray(VALID)
    data[position] ^= xor
    error, peak = _read_bounded_memory(bytes(data))
    assert error is not None and peak < BOUND


@settings(max_examples=60, deadline=None)
@given(st.integers(0, len(VALID) - 1))
def test_any_truncation_is_refused(size):
    error, peak = _read_bounded_memory(VALID[:size])
    assert error is not None and peak < BOUND


@settings(max_examples=400, deadline=None)
@given(st.lists(st.tuples(st.integers(0, len(VALID) - 1), st.integers(1, 255)), min_size=1, max_size=4),
       st.integers(0, len(VALID)))
def test_resealed_mutations_fail_only_with_shard_format_error(flips, keep):
    # checksums recomputed, so flips reach the index, zstd and record checks behind them
    data = bytearray(VALID[:max(keep, HEADER_SIZE)])
    for position, xor in flips:
        if position < len(data):
            data[position] ^= xor
    _, peak = _read_bounded_memory(reseal(bytes(data)))
    assert peak < BOUND


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1, max_size=6),
       st.integers(0, 10_000))
def test_mutated_records_fail_only_with_shard_format_error(changes, keep):
    record = bytearray(encode_sample(incompressible(0) | {"e": np.zeros((2, 0, 3), np.float16)}))
    for position, value in changes:
        record[position % len(record)] = value
    record = record[:keep % (len(record) + 1)]
    try:
        got = decode_sample(bytes(record), where="r")
    except ShardFormatError:
        return
    assert sum(a.nbytes for a in got.values()) <= len(record)
