"""The config hashes stored in shard sets, checkpoints and static-map caches stay what they were: a
manifest's ``config_hash`` and a TOFG config's, pinned to the values the code gave when they were
first written down, so that shards, checkpoints and caches built before still match."""

from __future__ import annotations

from tofg_data.configs import config_hash
from tofg_data.tofg.config import preset

# sha256 of the canonical JSON (sorted keys, no spaces, ASCII) of each preset's to_dict()
PRESET_HASHES = {"paper": "b5c8cb9317dcb9aeb7b880737e7befa5bb7639d3438829340d15ab691374c74a",
                 "fast": "a2a1ba03419bcdcd6726f7fd7e529d0fa5f9a7338f9913817f4809a700ea9cad"}
# a manifest's config as `tofg-data build --preset fast` writes it
BUILD_CONFIG = {"tofg": preset("fast").to_dict(), "storage": "factorised", "samples_per_shard": 64, "zstd_level": 3,
                "splits": ["train", "val", "test"]}
BUILD_HASH = "aa8732c622c6d68b217d20dcaa73d456ed246e0aa8bb5693027521b9fc96189f"


def test_the_presets_hash_as_before():
    assert {name: preset(name).config_hash() for name in PRESET_HASHES} == PRESET_HASHES


def test_a_manifest_config_hashes_as_before():
    assert config_hash(BUILD_CONFIG) == BUILD_HASH
    assert config_hash(dict(reversed(BUILD_CONFIG.items()))) == BUILD_HASH  # the order of keys plays no part
