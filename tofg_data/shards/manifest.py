"""``manifest.json``: what a shard set holds (shards with sizes and sha256, splits, config and its
hash, code version, sources, failures), written last and atomically, read back strictly."""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tofg_data.atomic_files import write_text_atomic
from tofg_data.configs import canonical_json, config_hash
from tofg_data.shards.format import (FORMAT_VERSION, HEADER_SIZE, INDEX_ENTRY_SIZE, MAX_SAMPLES, ShardFormatError,
                                     open_regular)
from tofg_data.shards.remote import Location, read_bounded, read_remote

MANIFEST_NAME = "manifest.json"
FORMAT_NAME = "tofg-shards"
MAX_MANIFEST_BYTES = 64 << 20
SOURCE_KINDS = ("logs", "scenarios")

_SPLIT = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
_SPLIT_LABEL = "split name ([A-Za-z0-9][A-Za-z0-9_.-]*, at most 64 characters)"
_SEGMENT = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}")
_SHA256 = re.compile(r"[0-9a-f]{64}")
_MAX_PATH_DEPTH = 8
_KEYS = ("code_version", "config", "config_hash", "failures", "format", "format_version", "shards", "sources")
_SHARD_KEYS = ("bytes", "file", "samples", "sha256", "split")
_FAILURE_KEYS = ("anchor_token", "log", "reason", "split")


@dataclass(frozen=True)
class ShardEntry:
    """One shard: ``file`` is a relative POSIX path inside the shard set's folder."""

    file: str
    split: str
    samples: int
    bytes: int
    sha256: str


@dataclass(frozen=True)
class Failure:
    """A sample that could not be built, and why (listed, never silently dropped)."""

    log: str
    anchor_token: str
    split: str
    reason: str


@dataclass(frozen=True)
class Manifest:
    """The whole manifest. ``sources`` maps "logs" and "scenarios" each to {file name: sha256}.
    Build one with ``Manifest.create`` (it sets the version and the config hash; a kind left
    out of ``sources`` is empty)."""

    format_version: int
    config: dict[str, Any]
    config_hash: str
    code_version: str
    shards: tuple[ShardEntry, ...]
    sources: dict[str, dict[str, str]]
    failures: tuple[Failure, ...]

    @classmethod
    def create(cls, *, config: Mapping[str, Any], code_version: str, shards: Iterable[ShardEntry],
               sources: Mapping[str, Mapping[str, str]], failures: Iterable[Failure] = ()) -> Manifest:
        """A manifest of the current format version with ``config`` normalised to plain JSON
        and hashed, and failures sorted (so worker scheduling cannot reorder them). Shards keep
        their order: it is the order samples are read in."""
        unknown = set(sources) - set(SOURCE_KINDS)
        if unknown:
            raise ValueError(f"sources: unknown kinds {sorted(unknown)} (known: {', '.join(SOURCE_KINDS)})")
        plain = json.loads(canonical_json(config))
        return cls(FORMAT_VERSION, plain, config_hash(plain), code_version, tuple(shards),
                   {kind: dict(sorted(sources.get(kind, {}).items())) for kind in SOURCE_KINDS},
                   tuple(sorted(failures, key=lambda f: (f.split, f.log, f.anchor_token, f.reason))))

    @property
    def splits(self) -> tuple[str, ...]:
        """Names of the splits that have shards, sorted."""
        return tuple(sorted({s.split for s in self.shards}))

    def split_shards(self, split: str) -> tuple[ShardEntry, ...]:
        """The shards of ``split`` in manifest order; ``KeyError`` naming the splits there are."""
        shards = tuple(s for s in self.shards if s.split == split)
        if not shards:
            raise KeyError(f"no split {split!r} in this shard set (splits: {', '.join(self.splits) or 'none'})")
        return shards

    def to_json(self) -> str:
        """The manifest's text: sorted keys, ASCII, two-space indent, final newline."""
        return json.dumps(_to_object(self), sort_keys=True, indent=2, ensure_ascii=True, allow_nan=False) + "\n"


def _to_object(m: Manifest) -> dict[str, Any]:
    return {
        "format": FORMAT_NAME, "format_version": m.format_version, "config": m.config, "config_hash": m.config_hash,
        "code_version": m.code_version,
        "shards": [{"file": s.file, "split": s.split, "samples": s.samples, "bytes": s.bytes, "sha256": s.sha256}
                   for s in m.shards],
        "sources": m.sources,
        "failures": [{"log": f.log, "anchor_token": f.anchor_token, "split": f.split, "reason": f.reason}
                     for f in m.failures],
    }


def write_manifest(root: Path, manifest: Manifest) -> Path:
    """Validate ``manifest`` as a reader would, then write ``root/manifest.json`` atomically.
    Call it last, after every shard is in place: its presence means the set is complete."""
    path = Path(root) / MANIFEST_NAME
    text = manifest.to_json()
    parse_manifest(text.encode("ascii"), where=str(path))  # refuse to write what could not be read back
    write_text_atomic(path, text)
    return path


def check_relative_path(path: object) -> str | None:
    """Why ``path`` is not acceptable as a file inside a shard set (None if it is): relative
    POSIX, at most 8 levels, segments of [A-Za-z0-9_.-] not starting with a dot or dash (so no
    '..', hidden or temporary files), never the manifest itself."""
    if not isinstance(path, str) or not path:
        return "not a non-empty string"
    if path.startswith("/") or "\\" in path or ":" in path:
        return "absolute path, drive, URL or backslash: paths must be relative and inside the folder"
    segments = path.split("/")
    if ".." in segments:
        return "'..' would escape the folder"
    if len(segments) > _MAX_PATH_DEPTH:
        return f"more than {_MAX_PATH_DEPTH} levels deep"
    bad = next((s for s in segments if not _SEGMENT.fullmatch(s)), None)
    if bad is not None:
        return f"segment {bad!r} is not [A-Za-z0-9_][A-Za-z0-9_.-]* (at most 128 characters)"
    if path == MANIFEST_NAME:
        return "names the manifest itself"
    return None


def _exact_keys(obj: object, keys: tuple[str, ...], what: str, fail) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise fail(f"{what} is not a JSON object")
    if sorted(obj) != sorted(keys):
        missing, extra = sorted(set(keys) - set(obj)), sorted(set(obj) - set(keys))
        raise fail(f"{what}: " + "; ".join(([f"missing {', '.join(missing)}"] if missing else [])
                                           + ([f"unknown {', '.join(extra)}"] if extra else [])))
    return obj


def _int(value: object, minimum: int, what: str, fail) -> int:
    if type(value) is not int or value < minimum:
        raise fail(f"{what} is {value!r}, not an integer >= {minimum}")
    return value


def _str(value: object, what: str, fail, pattern: re.Pattern[str] | None = None, label: str = "name") -> str:
    if not isinstance(value, str) or not value:
        raise fail(f"{what} is {value!r}, not a non-empty string")
    if pattern is not None and not pattern.fullmatch(value):
        raise fail(f"{what} is {value!r}, not a valid {label}")
    return value


def _sha256(value: object, what: str, fail) -> str:
    return _str(value, what, fail, _SHA256, "sha256 (64 lowercase hex digits)")


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise ValueError(f"duplicate key {next(k for k in keys if keys.count(k) > 1)!r}")
    return dict(pairs)


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def parse_manifest(data: bytes, *, where: str) -> Manifest:
    """Parse and validate manifest bytes; ``where`` names them in errors (``ShardFormatError``).
    Every field is checked: types, the format name and version, the config hash, shard paths
    (relative, inside the folder, no duplicates), sizes, sha256s, split names, sources, failures."""
    def fail(reason: str) -> ShardFormatError:
        return ShardFormatError(where, reason)

    if len(data) > MAX_MANIFEST_BYTES:
        raise fail(f"manifest is over {MAX_MANIFEST_BYTES} bytes")
    try:
        obj = json.loads(data.decode("utf-8"), object_pairs_hook=_no_duplicate_keys, parse_constant=_refuse_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise fail(f"not valid JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise fail("manifest is not a JSON object")
    if obj.get("format") != FORMAT_NAME:
        raise fail(f"format is {obj.get('format')!r}, not {FORMAT_NAME!r}")
    if obj.get("format_version") != FORMAT_VERSION or type(obj.get("format_version")) is not int:
        raise fail(f"format version {obj.get('format_version')!r} is not supported "
                   f"(this reader reads {FORMAT_VERSION})")
    _exact_keys(obj, _KEYS, "manifest", fail)
    config = obj["config"]
    if not isinstance(config, dict):
        raise fail("config is not a JSON object")
    digest = _sha256(obj["config_hash"], "config_hash", fail)
    try:
        actual = config_hash(config)
    except ValueError as exc:  # a number JSON reads as infinity, e.g. 1e999
        raise fail(f"config cannot be hashed ({exc})") from None
    if digest != actual:
        raise fail(f"config_hash {digest} does not match the config (its hash is {actual})")
    code_version = _str(obj["code_version"], "code_version", fail)

    if not isinstance(obj["shards"], list):
        raise fail("shards is not a list")
    shards, seen = [], set()
    for i, raw in enumerate(obj["shards"]):
        what = f"shards[{i}]"
        s = _exact_keys(raw, _SHARD_KEYS, what, fail)
        reason = check_relative_path(s["file"])
        if reason is not None:
            raise fail(f"{what}.file {s['file']!r}: {reason}")
        if s["file"].casefold() in seen:  # casefold: two names one case-insensitive disk would merge
            raise fail(f"{what}.file {s['file']!r} is listed twice")
        seen.add(s["file"].casefold())
        samples = _int(s["samples"], 0, f"{what}.samples", fail)
        if samples > MAX_SAMPLES:  # the shard header's own limit
            raise fail(f"{what}.samples is {samples}; a shard holds at most {MAX_SAMPLES}")
        size = _int(s["bytes"], HEADER_SIZE, f"{what}.bytes", fail)
        if size < HEADER_SIZE + samples * (INDEX_ENTRY_SIZE + 1):
            raise fail(f"{what}: {size} bytes cannot hold {samples} samples")
        split = _str(s["split"], f"{what}.split", fail, _SPLIT, _SPLIT_LABEL)
        shards.append(ShardEntry(s["file"], split, samples, size, _sha256(s["sha256"], f"{what}.sha256", fail)))

    sources = _exact_keys(obj["sources"], SOURCE_KINDS, "sources", fail)
    for kind, files in sources.items():
        if not isinstance(files, dict):
            raise fail(f"sources.{kind} is not a JSON object of file name -> sha256")
        for name, sha in files.items():
            _str(name, f"sources.{kind} file name", fail)
            _sha256(sha, f"sources.{kind}[{name!r}]", fail)

    if not isinstance(obj["failures"], list):
        raise fail("failures is not a list")
    failures = []
    for i, raw in enumerate(obj["failures"]):
        f = _exact_keys(raw, _FAILURE_KEYS, f"failures[{i}]", fail)
        failures.append(Failure(_str(f["log"], f"failures[{i}].log", fail),
                                _str(f["anchor_token"], f"failures[{i}].anchor_token", fail),
                                _str(f["split"], f"failures[{i}].split", fail, _SPLIT, _SPLIT_LABEL),
                                _str(f["reason"], f"failures[{i}].reason", fail)))
    return Manifest(FORMAT_VERSION, config, digest, code_version, tuple(shards), sources, tuple(failures))


def read_manifest(root_or_url: str | Path | Location) -> Manifest:
    """Read and validate the manifest of a shard set in a local folder or at a URL. A local one
    must be a regular file (never a FIFO or a device, which could block or never end); a remote
    one is read within the network deadline."""
    location = root_or_url if isinstance(root_or_url, Location) else Location.parse(root_or_url)
    where = location.name(MANIFEST_NAME)
    if location.root is not None:
        with open(open_regular(location.root / MANIFEST_NAME), "rb") as f:
            # in one read of the file's size (+1, to see growth): a small manifest costs no 8 MiB buffer
            size = os.fstat(f.fileno()).st_size
            data = read_bounded(f, MAX_MANIFEST_BYTES, where=where, chunk_bytes=min(size, MAX_MANIFEST_BYTES) + 1)
    else:
        with location.open_remote(MANIFEST_NAME) as f:
            data = read_remote(f, MAX_MANIFEST_BYTES, where=where)
    return parse_manifest(data, where=where)
