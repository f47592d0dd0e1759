"""Helpers shared by the shard-format tests: small samples, shard sets on disk, resealing a
mutated shard (recomputing its crc32s so a change gets past them to the checks behind)."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from tofg_data.shards import Failure, Manifest, ShardEntry, ShardWriter, write_manifest
from tofg_data.shards.format import HEADER_SIZE, INDEX_DTYPE, INDEX_ENTRY_SIZE

SOURCES = {"logs": {"2021.05.12.22.00.38_veh-35_01008_01518": "a" * 64},
           "scenarios": {"lane_changes.parquet": "b" * 64}}


def sample(i: int) -> dict[str, np.ndarray]:
    """A small TOFG-like sample whose tensors all depend on ``i`` (``id`` holds ``i``)."""
    rng = np.random.default_rng(i)
    n = 3 + i % 4
    return {
        "id": np.array(i, dtype=np.int64),
        "node_features": rng.standard_normal((n, 5)).astype(np.float32),
        "edge_index": np.stack([np.arange(n, dtype=np.int32), (np.arange(n, dtype=np.int32) + 1) % n]),
        "edge_type": (np.arange(n) % 3).astype(np.uint8),
        "valid": np.arange(n) % 2 == 0,
    }


def write_shard(path: Path, samples: list[dict[str, np.ndarray]]) -> bytes:
    """Write ``samples`` to ``path``; return the file's bytes."""
    with ShardWriter(path) as w:
        for s in samples:
            w.add(s)
    return path.read_bytes()


def write_set(root: Path, layout: dict[str, list[int]], *, config: dict | None = None) -> Manifest:
    """A shard set at ``root``: ``layout`` maps split -> samples per shard; sample ids run
    0, 1, 2, ... through each split's shards in order. Returns the manifest written."""
    shards = []
    for split, counts in layout.items():
        first = 0
        for k, count in enumerate(counts):
            with ShardWriter(root / split / f"shard-{k:05d}.tofg") as w:
                for i in range(first, first + count):
                    w.add(sample(i))
            info = w.close()
            shards.append(ShardEntry(f"{split}/{info.file}", split, info.samples, info.bytes, info.sha256))
            first += count
    manifest = Manifest.create(config=config or {"preset": "test", "seed": 0}, code_version="test", shards=shards,
                               sources=SOURCES, failures=[Failure("log-a", "00ff", "train", "map missing")])
    write_manifest(root, manifest)
    return manifest


def reseal(data: bytes) -> bytes:
    """``data`` with the header/index crc32 and every frame's crc32 recomputed from its content,
    so that a mutation is seen by the checks behind the checksums. The index is read as far as
    the (possibly mutated) header and file allow."""
    buf = bytearray(data)
    if len(buf) < HEADER_SIZE:
        return bytes(buf)
    n, _ = struct.unpack_from("<QQ", buf, 16)
    n = min(n, (len(buf) - HEADER_SIZE) // INDEX_ENTRY_SIZE)
    index = np.frombuffer(buf, dtype=INDEX_DTYPE, count=n, offset=HEADER_SIZE).copy()
    offsets = [int(o) for o in index["offset"]]
    for i, (start, end) in enumerate(zip(offsets, offsets[1:] + [len(buf)])):
        if 0 <= start < end <= len(buf):
            index["crc32"][i] = zlib.crc32(buf[start:end])
    buf[HEADER_SIZE:HEADER_SIZE + n * INDEX_ENTRY_SIZE] = index.tobytes()
    struct.pack_into("<I", buf, 12, zlib.crc32(bytes(buf[16:HEADER_SIZE + n * INDEX_ENTRY_SIZE])))
    return bytes(buf)
