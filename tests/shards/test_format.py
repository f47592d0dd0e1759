"""Shard format: exact bytes of a record and a shard, round trips (hypothesis over dtypes and
shapes), determinism, writer and reader behaviour, encode-time errors."""

from __future__ import annotations

import hashlib
import struct
import zlib

import numpy as np
import pytest
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tests.shards import sample, write_shard
from tofg_data.shards import ShardReader, ShardWriter, decode_sample, encode_sample
from tofg_data.shards import reader as reader_module
from tofg_data.shards.format import DTYPES, HEADER_SIZE, MAGIC, MAX_NAME_LEN, ShardFormatError

ALL_DTYPES = ["?", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "f2", "f4", "f8"]


def as_stored(a: np.ndarray) -> bytes:
    """What a tensor's data bytes must be on disk: little-endian, C order."""
    return np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<")).tobytes()


def assert_same_sample(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert list(got) == list(want)
    for name, a in want.items():
        b = got[name]
        assert b.shape == a.shape and b.dtype == a.dtype.newbyteorder("<") and b.dtype.byteorder in "<|="
        assert b.flags.c_contiguous and b.flags.writeable
        assert b.tobytes() == as_stored(a)


def test_record_bytes_exactly_as_specified():
    record = encode_sample({"ab": np.array([1, 2], dtype="<u2"), "s": np.array(-1, dtype="<i1")})
    assert record == bytes.fromhex(
        "02000000" "00000000"                                            # 2 tensors, reserved
        "02050100" "6162" "0000" "0200000000000000" "01000200" "00000000"  # ab: uint16 (2,), pad
        "01020000" "73" "000000" "ff" "00000000000000")                  # s: int8 scalar, pad
    got = decode_sample(record, where="x")
    assert got["ab"].tolist() == [1, 2] and got["s"].shape == () and int(got["s"]) == -1


def test_shard_bytes_exactly_as_specified(tmp_path):
    s = {"ab": np.array([1, 2], dtype="<u2")}
    data = write_shard(tmp_path / "one.tofg", [s, s])
    record = encode_sample(s)
    frame = zstandard.ZstdCompressor(level=3, write_content_size=True, write_checksum=False).compress(record)
    first = HEADER_SIZE + 2 * 16
    index = struct.pack("<QII", first, len(record), zlib.crc32(frame)) + \
        struct.pack("<QII", first + len(frame), len(record), zlib.crc32(frame))
    body = struct.pack("<QQ", 2, first + 2 * len(frame)) + index
    assert data == MAGIC + struct.pack("<II", 1, zlib.crc32(body)) + body + frame + frame
    params = zstandard.get_frame_parameters(frame)
    assert (params.content_size, params.has_checksum, params.dict_id) == (len(record), False, 0)


def test_every_dtype_and_rank_round_trips(tmp_path):
    want = {f"t{code}_{nd}": np.arange(2 ** nd, dtype=dt).reshape((2,) * nd) for code, dt in DTYPES.items()
            for nd in (0, 1, 8) if code != 1}
    want |= {"flags": np.array([[True, False, True]]), "empty": np.zeros((0, 3, 7), np.float32),
             "big_endian": np.arange(6, dtype=">f8").reshape(2, 3), "strided": np.arange(20, dtype=np.int16)[::3],
             "fortran": np.asfortranarray(np.arange(12, dtype=np.uint32).reshape(3, 4))}
    assert_same_sample(decode_sample(encode_sample(want), where="x"), want)
    write_shard(tmp_path / "s.tofg", [want, want])
    with ShardReader(tmp_path / "s.tofg") as r:
        assert_same_sample(r[1], want)
        assert_same_sample(next(iter(r)), want)


tensor = st.tuples(st.sampled_from(ALL_DTYPES), st.sampled_from("<>"),
                   hnp.array_shapes(min_dims=0, max_dims=8, min_side=0, max_side=3)).flatmap(
    lambda t: hnp.arrays(np.dtype(t[0]).newbyteorder(t[1]), t[2]))
samples = st.dictionaries(st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,63}", fullmatch=True), tensor, min_size=0,
                          max_size=5)


@settings(max_examples=150, deadline=None)
@given(st.lists(samples, min_size=0, max_size=4))
def test_random_samples_round_trip_through_a_shard(tmp_path_factory, batch):
    path = tmp_path_factory.mktemp("rt") / "s.tofg"
    data = write_shard(path, batch)
    with ShardReader(path) as r:
        assert len(r) == len(batch)
        for got, want in zip(r, batch, strict=True):
            assert_same_sample(got, want)
        for i in reversed(range(len(batch))):
            assert_same_sample(r[i], batch[i])
    assert write_shard(path, batch) == data


def test_same_samples_same_bytes_and_info(tmp_path):
    batch = [sample(i) for i in range(20)]
    with ShardWriter(tmp_path / "a.tofg") as a:
        for s in batch:
            a.add(s)
    with ShardWriter(tmp_path / "b.tofg") as b:
        for s in batch:
            b.add({k: v.copy() for k, v in s.items()})
    ia, ib = a.close(), b.close()
    assert (tmp_path / "a.tofg").read_bytes() == (tmp_path / "b.tofg").read_bytes()
    assert (ia.samples, ia.bytes, ia.sha256) == (ib.samples, ib.bytes, ib.sha256) == \
        (20, (tmp_path / "a.tofg").stat().st_size, hashlib.sha256((tmp_path / "a.tofg").read_bytes()).hexdigest())
    assert ia.file == "a.tofg"
    with ShardWriter(tmp_path / "c.tofg") as c:
        for s in reversed(batch):
            c.add(s)
    assert c.close().sha256 != ia.sha256


def test_writer_counts_closes_once_and_writes_nothing_on_error(tmp_path):
    w = ShardWriter(tmp_path / "x" / "w.tofg", zstd_level=19)
    assert (w.samples, w.nbytes) == (0, HEADER_SIZE)
    w.add(sample(0))
    w.add(sample(1))
    expected = w.nbytes
    info = w.close()
    assert (info.samples, info.bytes) == (2, expected) and w.close() is info
    assert (tmp_path / "x" / "w.tofg").stat().st_size == expected
    with pytest.raises(ValueError, match="writer is closed"):
        w.add(sample(2))
    with pytest.raises(RuntimeError), ShardWriter(tmp_path / "gone.tofg") as w2:
        w2.add(sample(0))
        raise RuntimeError("build failed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]
    with pytest.raises(ValueError, match="zstd level 0"):
        ShardWriter(tmp_path / "l.tofg", zstd_level=0)


@pytest.mark.parametrize(("tensors", "message"), [
    ({"1x": np.zeros(1)}, "tensor name '1x': not an ASCII identifier"),
    ({"a" * (MAX_NAME_LEN + 1): np.zeros(1)}, "not an ASCII identifier of 1 to 64"),
    ({"é": np.zeros(1)}, "tensor name 'é'"),
    ({"c": np.zeros(2, np.complex64)}, "tensor 'c': dtype complex64 is not storable"),
    ({"o": np.array([None])}, "tensor 'o': dtype object is not storable"),
    ({"u": np.array(["ab"])}, "tensor 'u': dtype <U2 is not storable"),
    ({"r": np.zeros(2, dtype=[("a", "<i4")])}, "tensor 'r': dtype"),
    ({"d": np.zeros((1,) * 9)}, "tensor 'd': 9 dimensions; at most 8"),
    ({"l": [1, 2]}, "tensor 'l': a numpy array is required, got list"),
])
def test_writer_refuses_unstorable_tensors_naming_shard_sample_and_tensor(tmp_path, tensors, message):
    w = ShardWriter(tmp_path / "bad.tofg")
    w.add(sample(0))
    with pytest.raises((ValueError, TypeError)) as info:
        w.add(tensors)
    assert str(info.value).startswith(f"{tmp_path / 'bad.tofg'}: sample 1: ") and message in str(info.value)
    assert w.close().samples == 1


def test_reader_index_errors_and_chunked_iteration(tmp_path, monkeypatch):
    batch = [sample(i) for i in range(9)]
    write_shard(tmp_path / "s.tofg", batch)
    # buffers smaller than one frame and than a few frames: reads realign and grow as needed
    for chunk in (64, 700, 1 << 20):
        monkeypatch.setattr(reader_module, "READ_CHUNK", chunk)
        with ShardReader(tmp_path / "s.tofg") as r:
            assert [int(s["id"]) for s in r] == list(range(9))
    with ShardReader(tmp_path / "s.tofg") as r:
        assert int(r[-1]["id"]) == 8 and r.nbytes == (tmp_path / "s.tofg").stat().st_size
        with pytest.raises(IndexError, match=r"s\.tofg: sample 9 out of range \(the shard holds 9\)"):
            r[9]
    with pytest.raises(ValueError, match="reader is closed"):
        r[0]


def test_decoded_arrays_are_independent_writable_buffers(tmp_path):
    write_shard(tmp_path / "s.tofg", [sample(0)])
    with ShardReader(tmp_path / "s.tofg") as r:
        a, b = r[0], r[0]
    a["node_features"][:] = 0
    assert np.array_equal(b["node_features"], sample(0)["node_features"])


def test_decode_sample_of_read_only_bytes_gives_writable_copies():
    record = encode_sample(sample(3))
    got = decode_sample(record, where="x")
    assert_same_sample(got, sample(3))
    got["node_features"][:] = 0
    assert_same_sample(decode_sample(record, where="x"), sample(3))


def test_shard_format_error_message_and_pickle():
    import pickle

    e = ShardFormatError("train/shard-00003.tofg", "frame checksum mismatch", 7)
    assert str(e) == "train/shard-00003.tofg: sample 7: frame checksum mismatch"
    assert str(ShardFormatError("m.json", "bad")) == "m.json: bad"
    again = pickle.loads(pickle.dumps(e))
    assert (again.path, again.reason, again.sample, str(again)) == (e.path, e.reason, e.sample, str(e))
