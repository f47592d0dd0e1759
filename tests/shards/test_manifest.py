"""manifest.json: exact text, determinism, round trip, and every malformed field refused with a
message naming the manifest and the field."""

from __future__ import annotations

import hashlib
import json

import pytest

from tests.shards import SOURCES, write_set
from tofg_data.shards import Failure, Manifest, ShardEntry, ShardFormatError, config_hash, read_manifest, write_manifest
from tofg_data.shards import manifest as manifest_module

SHA = "0123456789abcdef" * 4
ENTRY = ShardEntry("train/shard-00000.tofg", "train", 2, 100, SHA)


def small_manifest(**changes) -> Manifest:
    fields = {"config": {"b": [1, 2], "a": {"y": 1.5, "x": None}}, "code_version": "0.1.0", "shards": [ENTRY],
              "sources": {"logs": {"log-b": "b" * 64, "log-a": "a" * 64}},
              "failures": [Failure("log-b", "ff", "val", "NaN pose"), Failure("log-a", "00", "train", "no map")]}
    return Manifest.create(**(fields | changes))


def test_manifest_text_exactly(tmp_path):
    path = write_manifest(tmp_path, small_manifest())
    assert path == tmp_path / "manifest.json"
    digest = hashlib.sha256(b'{"a":{"x":null,"y":1.5},"b":[1,2]}').hexdigest()
    assert path.read_text() == f"""{{
  "code_version": "0.1.0",
  "config": {{
    "a": {{
      "x": null,
      "y": 1.5
    }},
    "b": [
      1,
      2
    ]
  }},
  "config_hash": "{digest}",
  "failures": [
    {{
      "anchor_token": "00",
      "log": "log-a",
      "reason": "no map",
      "split": "train"
    }},
    {{
      "anchor_token": "ff",
      "log": "log-b",
      "reason": "NaN pose",
      "split": "val"
    }}
  ],
  "format": "tofg-shards",
  "format_version": 1,
  "shards": [
    {{
      "bytes": 100,
      "file": "train/shard-00000.tofg",
      "samples": 2,
      "sha256": "{SHA}",
      "split": "train"
    }}
  ],
  "sources": {{
    "logs": {{
      "log-a": "{"a" * 64}",
      "log-b": "{"b" * 64}"
    }},
    "scenarios": {{}}
  }}
}}
"""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json"]  # no temporary left behind


def test_round_trip_and_order_independence(tmp_path):
    m = small_manifest()
    write_manifest(tmp_path, m)
    assert read_manifest(tmp_path) == m and read_manifest(str(tmp_path)) == m
    assert read_manifest(f"file://{tmp_path}") == m
    shuffled = small_manifest(config={"a": {"x": None, "y": 1.5}, "b": (1, 2)},
                              sources={"logs": {"log-a": "a" * 64, "log-b": "b" * 64}},
                              failures=list(reversed(m.failures)))
    assert shuffled.to_json() == m.to_json()
    assert m.config_hash == config_hash({"b": [1, 2], "a": {"x": None, "y": 1.5}})
    assert m.splits == ("train",) and m.split_shards("train") == (ENTRY,)
    with pytest.raises(KeyError, match="no split 'test' in this shard set \\(splits: train\\)"):
        m.split_shards("test")


def test_real_set_round_trips(tmp_path):
    m = write_set(tmp_path, {"train": [2, 3], "val": [1]})
    assert read_manifest(tmp_path) == m
    assert [(s.file, s.split, s.samples) for s in m.shards] == [
        ("train/shard-00000.tofg", "train", 2), ("train/shard-00001.tofg", "train", 3),
        ("val/shard-00000.tofg", "val", 1)]
    assert m.sources == SOURCES


def test_create_refuses_unknown_source_kinds():
    with pytest.raises(ValueError, match=r"sources: unknown kinds \['maps'\]"):
        small_manifest(sources={"maps": {}})


def valid_object() -> dict:
    return json.loads(small_manifest().to_json())


def shard(**changes) -> dict:
    return {"file": "train/a.tofg", "split": "train", "samples": 1, "bytes": 49, "sha256": SHA} | changes


def with_shards(*shards: dict) -> dict:
    return valid_object() | {"shards": list(shards)}


BAD = [
    (b"{not json", "not valid JSON"),
    (b'{"format": "tofg-shards", "format": "x"}', "not valid JSON (duplicate key 'format')"),
    (b"[]", "manifest is not a JSON object"),
    (valid_object() | {"format": "mds"}, "format is 'mds', not 'tofg-shards'"),
    (valid_object() | {"format_version": 2}, "format version 2 is not supported (this reader reads 1)"),
    (valid_object() | {"format_version": True}, "format version True is not supported"),
    ({k: v for k, v in valid_object().items() if k != "sources"}, "manifest: missing sources"),
    (valid_object() | {"extra": 1}, "manifest: unknown extra"),
    (valid_object() | {"config": [1]}, "config is not a JSON object"),
    (valid_object() | {"config": {"a": 2}}, "does not match the config"),
    (valid_object() | {"config_hash": "ABC"}, "config_hash is 'ABC', not a valid sha256"),
    (valid_object() | {"code_version": ""}, "code_version is '', not a non-empty string"),
    (valid_object() | {"shards": {}}, "shards is not a list"),
    (with_shards(shard(file="../outside.tofg")), "shards[0].file '../outside.tofg': '..' would escape the folder"),
    (with_shards(shard(file="train/../../x.tofg")), "'..' would escape the folder"),
    (with_shards(shard(file="/etc/passwd")), "shards[0].file '/etc/passwd': absolute path"),
    (with_shards(shard(file="C:/x.tofg")), "absolute path, drive, URL"),
    (with_shards(shard(file="http://evil/x")), "absolute path, drive, URL"),
    (with_shards(shard(file="train\\x.tofg")), "backslash"),
    (with_shards(shard(file="train/.x.tofg.tmp-1")), "segment '.x.tofg.tmp-1' is not"),
    (with_shards(shard(file="train//x.tofg")), "segment '' is not"),
    (with_shards(shard(file="manifest.json")), "names the manifest itself"),
    (with_shards(shard(file="/".join("a" * 9))), "more than 8 levels deep"),
    (with_shards(shard(file=3)), "shards[0].file 3: not a non-empty string"),
    (with_shards(shard(), shard()), "shards[1].file 'train/a.tofg' is listed twice"),
    (with_shards(shard(), shard(file="TRAIN/A.tofg")), "shards[1].file 'TRAIN/A.tofg' is listed twice"),
    (with_shards(shard(samples=-1)), "shards[0].samples is -1, not an integer >= 0"),
    (with_shards(shard(samples=True)), "shards[0].samples is True, not an integer"),
    (with_shards(shard(bytes=1.5)), "shards[0].bytes is 1.5, not an integer >= 32"),
    (with_shards(shard(samples=10, bytes=100)), "shards[0]: 100 bytes cannot hold 10 samples"),
    (with_shards(shard(samples=1 << 40, bytes=1 << 50)), "shards[0].samples is 1099511627776; a shard holds at most "
                                                        "16777216"),
    (with_shards(shard(sha256="z" * 64)), "shards[0].sha256 is"),
    (with_shards(shard(split="a b")), "shards[0].split is 'a b', not a valid split name"),
    (with_shards(shard(extra=1)), "shards[0]: unknown extra"),
    (with_shards(["x"]), "shards[0] is not a JSON object"),
    (valid_object() | {"sources": {"logs": {}}}, "sources: missing scenarios"),
    (valid_object() | {"sources": {"logs": [], "scenarios": {}}}, "sources.logs is not a JSON object"),
    (valid_object() | {"sources": {"logs": {"l": "x"}, "scenarios": {}}},
     "sources.logs['l'] is 'x', not a valid sha256"),
    (valid_object() | {"failures": [{"log": "l", "split": "train", "reason": "r"}]},
     "failures[0]: missing anchor_token"),
    (valid_object() | {"failures": [{"log": "l", "anchor_token": "t", "split": "train", "reason": ""}]},
     "failures[0].reason is '', not a non-empty string"),
]


@pytest.mark.parametrize(("content", "message"), BAD, ids=[m for _, m in BAD])
def test_malformed_manifest_refused_naming_it_and_the_field(tmp_path, content, message):
    path = tmp_path / "manifest.json"
    path.write_bytes(content if isinstance(content, bytes) else json.dumps(content).encode())
    with pytest.raises(ShardFormatError) as info:
        read_manifest(tmp_path)
    assert str(info.value).startswith(f"{path}: ") and message in str(info.value)


@pytest.mark.parametrize("constant", [b"NaN", b"Infinity", b"1e999"])
def test_non_finite_numbers_refused(tmp_path, constant):
    text = json.dumps(valid_object()).replace('"y": 1.5', '"y": ' + constant.decode())
    (tmp_path / "manifest.json").write_text(text)
    with pytest.raises(ShardFormatError, match="manifest.json: (not valid JSON|config cannot be hashed)"):
        read_manifest(tmp_path)


def test_oversized_and_deeply_nested_manifests_refused(tmp_path, monkeypatch):
    (tmp_path / "manifest.json").write_bytes(b"[" * 100_000 + b"]" * 100_000)
    with pytest.raises(ShardFormatError, match="manifest.json: not valid JSON"):
        read_manifest(tmp_path)
    monkeypatch.setattr(manifest_module, "MAX_MANIFEST_BYTES", 1000)
    (tmp_path / "manifest.json").write_text(small_manifest().to_json() + " " * 1000)
    with pytest.raises(ShardFormatError, match="manifest.json: more than 1000 bytes"):
        read_manifest(tmp_path)


def test_write_refuses_what_a_reader_would_refuse_and_writes_nothing(tmp_path):
    bad = small_manifest(shards=[ShardEntry("../x.tofg", "train", 1, 49, SHA)])
    with pytest.raises(ShardFormatError, match=r"shards\[0\].file '\.\./x\.tofg': '\.\.' would escape"):
        write_manifest(tmp_path, bad)
    assert list(tmp_path.iterdir()) == []
