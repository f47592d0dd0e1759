"""`tofg-data verify`: check a whole shard set (manifest, every shard's size, sha256 and
structure, every sample decodes) and report each problem, naming the shard and sample."""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tofg_data.shards.format import ShardFormatError
from tofg_data.shards.manifest import MANIFEST_NAME, Manifest, ShardEntry, read_manifest
from tofg_data.shards.remote import Location
from tofg_data.shards.reader import ShardReader, Transform
from tofg_data.shards.shard_set import DEFAULT_CACHE_MAX_BYTES, download, local_shard_path, sha256_file


@dataclass(frozen=True)
class Problem:
    """One thing wrong: ``shard`` is the manifest's path of the file (or ``manifest.json``)."""

    shard: str
    sample: int | None
    reason: str

    def __str__(self) -> str:
        where = self.shard if self.sample is None else f"{self.shard}: sample {self.sample}"
        return f"{where}: {self.reason}"


@dataclass(frozen=True)
class VerifyReport:
    """What ``verify_shards`` found: shards and samples checked, and every problem."""

    location: str
    shards: int
    samples: int
    problems: tuple[Problem, ...]

    @property
    def ok(self) -> bool:
        """True when nothing is wrong."""
        return not self.problems

    def __str__(self) -> str:
        head = f"{self.location}: {self.shards} shards, {self.samples} samples decoded, "
        return head + ("ok" if self.ok else f"{len(self.problems)} problems:\n" +
                       "\n".join(f"  {p}" for p in self.problems))


def _check_file(path: Path, entry: ShardEntry, sha256: str, transform: Transform | None) -> tuple[int, list[Problem]]:
    """Samples decoded and problems of one local shard file whose content hashes to ``sha256``."""
    problems = []
    size = path.stat().st_size
    if size != entry.bytes:
        problems.append(Problem(entry.file, None, f"file is {size} bytes, the manifest says {entry.bytes}"))
    if sha256 != entry.sha256:
        problems.append(Problem(entry.file, None, f"sha256 mismatch: the manifest says {entry.sha256}, "
                                                  f"the file has {sha256}"))
    try:
        reader = ShardReader(path)
    except ShardFormatError as exc:
        return 0, problems + [Problem(entry.file, exc.sample, exc.reason)]
    decoded = 0
    with reader:
        if len(reader) != entry.samples:
            problems.append(Problem(entry.file, None, f"holds {len(reader)} samples, the manifest says "
                                                      f"{entry.samples}"))
        for i in range(len(reader)):  # one by one, not streamed: a bad sample must not hide the ones after it
            try:
                reader.read(i, transform)
                decoded += 1
            except ShardFormatError as exc:
                problems.append(Problem(entry.file, exc.sample, exc.reason))
    return decoded, problems


def verify_shards(location: str | Path, *, sample_check: Callable[[Mapping[str, Any]], Transform] | None = None,
                  set_check: Callable[[Manifest], list[str]] | None = None,
                  max_download_bytes: int = DEFAULT_CACHE_MAX_BYTES) -> VerifyReport:
    """Check the shard set at a local folder or URL: the manifest parses and validates; each
    shard exists (remote ones are downloaded to a temporary folder, one at a time, each of at
    most ``max_download_bytes``), has the manifest's size, sha256 and sample count, has a valid
    header and index, and every sample decodes and passes ``sample_check(manifest config)``
    (what the reader of the set will run on it, e.g. ``tofg_data.tofg.factorised.materialiser``);
    and the manifest passes ``set_check`` (what the reader needs of the whole set, each problem
    a reason, e.g. ``tofg_data.tofg.factorised.training_problems``). A damaged shard is still
    decoded, so its bad samples are named."""
    loc = Location.parse(location)
    try:
        manifest = read_manifest(loc)
    except (ShardFormatError, OSError) as exc:
        reason = exc.reason if isinstance(exc, ShardFormatError) else f"cannot be read ({exc})"
        return VerifyReport(loc.text, 0, 0, (Problem(MANIFEST_NAME, None, reason),))
    problems = [Problem(MANIFEST_NAME, None, reason) for reason in (set_check(manifest) if set_check else ())]
    samples = 0
    transform = None if sample_check is None else sample_check(manifest.config)
    with tempfile.TemporaryDirectory(prefix="tofg-verify-") as tmp:
        for entry in manifest.shards:
            try:
                if loc.root is not None:
                    path = local_shard_path(loc.root, entry)
                    if not path.exists():
                        problems.append(Problem(entry.file, None, "listed in the manifest, missing"))
                        continue
                    digest = sha256_file(path)
                else:
                    path = Path(tmp) / "shard"
                    digest = download(loc, entry, path, max_download_bytes)[1]
                decoded, found = _check_file(path, entry, digest, transform)
            except ShardFormatError as exc:
                decoded, found = 0, [Problem(entry.file, exc.sample, exc.reason)]
            except OSError as exc:
                decoded, found = 0, [Problem(entry.file, None, f"cannot be read ({exc})")]
            samples += decoded
            problems += found
    return VerifyReport(loc.text, len(manifest.shards), samples, tuple(problems))
