"""TOFG shard format: samples (named numpy tensors) in checksummed zstd shard files with a
``manifest.json``, read back locally or over fsspec URLs without unpickling anything. The byte
layout is specified in README.md; ``ShardWriter``/``write_manifest`` write, ``ShardSet`` reads
for training, ``verify_shards`` checks a whole set."""

from __future__ import annotations

from tofg_data.shards.format import FORMAT_VERSION, ShardFormatError, decode_sample, encode_sample
from tofg_data.configs import config_hash
from tofg_data.shards.manifest import MANIFEST_NAME, Failure, Manifest, ShardEntry, read_manifest, write_manifest
from tofg_data.shards.reader import ShardReader
from tofg_data.shards.shard_set import ShardSet
from tofg_data.shards.verify import Problem, VerifyReport, verify_shards
from tofg_data.shards.writer import ShardInfo, ShardWriter

__all__ = ["FORMAT_VERSION", "MANIFEST_NAME", "Failure", "Manifest", "Problem", "ShardEntry", "ShardFormatError",
           "ShardInfo", "ShardReader", "ShardSet", "ShardWriter", "VerifyReport", "config_hash", "decode_sample",
           "encode_sample", "read_manifest", "verify_shards", "write_manifest"]
