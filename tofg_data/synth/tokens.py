"""Deterministic 8-byte tokens shaped like nuPlan's (the first 8 bytes of a UUID v5).

Real tokens look random and carry a ``5`` as their 13th hex digit, the version nibble of a name
based UUID v5 (docs/NUPLAN_FORMAT.md §1.2). ``uuid.uuid5`` per row would cost seconds per
million boxes, so the same shape is made vectorised: a splitmix64 hash of (log, table, row) with
the version nibble set. Within one call the inputs are distinct; the rare hash collision is
resolved by re-hashing with a salt, so every token of a table is unique.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pyarrow as pa

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


def name_key(*parts: object) -> int:
    """A 64-bit key from names (log name, table name): stable across runs and machines."""
    digest = hashlib.blake2b("/".join(map(str, parts)).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little")


def make_tokens(key: int, count: int) -> np.ndarray:
    """``count`` unique tokens for rows 0..count-1 of the table named by ``key``: (count, 8) uint8."""
    idx = np.arange(count, dtype=np.uint64)
    salt = np.zeros(count, dtype=np.uint64)
    with np.errstate(over="ignore"):
        base = np.uint64(key)
        while True:
            h = _splitmix64(_splitmix64(idx ^ base) + salt)
            raw = h.astype("<u8").view(np.uint8).reshape(count, 8).copy()
            raw[:, 6] = (raw[:, 6] & 0x0F) | 0x50  # the UUID v5 version nibble
            as_int = raw.view("<u8").ravel()
            _, first, counts = np.unique(as_int, return_index=True, return_counts=True)
            dup = np.ones(count, bool)
            dup[first] = False  # later copies of a value are re-hashed
            if not dup.any():
                return raw
            salt[dup] += np.uint64(1)


def token_array(raw: np.ndarray, valid: np.ndarray | None = None) -> pa.FixedSizeBinaryArray:
    """Tokens as an Arrow ``binary(8)`` column; ``valid=False`` rows become NULL."""
    n = len(raw)
    mask = None
    if valid is not None and not valid.all():
        mask = pa.array(valid, pa.bool_()).buffers()[1]
    return pa.FixedSizeBinaryArray.from_buffers(pa.binary(8), n, [mask, pa.py_buffer(np.ascontiguousarray(raw).tobytes())])


def hex_tokens(raw: np.ndarray) -> np.ndarray:
    """Tokens as 16-character lowercase hex strings, the way nuPlan prints them."""
    if not len(raw):
        return np.zeros(0, dtype="<U16")
    return np.frombuffer(np.ascontiguousarray(raw).tobytes().hex().encode(), dtype="S16").astype("<U16")
