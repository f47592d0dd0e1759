"""A shard set (a folder with ``manifest.json``) opened for training: local or over any fsspec URL,
remote shards cached locally, every shard sha256-verified before its first use, samples streamed
per (rank, DataLoader worker) or fetched by index."""

from __future__ import annotations

import bisect
import hashlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType

import numpy as np

from tofg_data.atomic_files import atomic_output, json_text, write_text_atomic
from tofg_data.shards.format import ShardFormatError, open_regular
from tofg_data.shards.manifest import Manifest, ShardEntry, read_manifest
from tofg_data.shards.remote import Location, remote_error
from tofg_data.shards.reader import ShardReader, Transform

_CHUNK = 8 << 20
# what the cache of one remote set may hold, downloads included: a server can never write more
DEFAULT_CACHE_MAX_BYTES = 64 * 10**9
_MARKERS = ".verified"  # cache subfolder; shard paths never start with a dot, so never collide
# the cache subfolder that downloaded files live in, and nothing else: whatever path a manifest lists, a
# download lands under it, never where other tools look (a --cache-dir of ~/.cache/tofg holds the kernels)
DOWNLOADS_DIR = "downloaded-shards"

# (real path, inode, size, mtime_ns, sha256) of files hashed in this process: each is hashed at most once
_VERIFIED: set[tuple[str, int, int, int, str]] = set()


def default_cache_dir(location: Location) -> Path:
    """``$XDG_CACHE_HOME`` (or ``~/.cache``) ``/tofg/shards/<hash of the location>``."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "tofg" / "shards" / hashlib.sha256(location.text.encode("utf-8")).hexdigest()[:16]


def sha256_file(path: Path) -> str:
    """sha256 (hex) of a file's content."""
    with open(open_regular(path), "rb") as f:  # never a FIFO (which would block) or a device
        return hashlib.file_digest(f, "sha256").hexdigest()


def local_shard_path(root: Path, entry: ShardEntry) -> Path:
    """The file of ``entry`` in the local set at ``root`` (resolved); refuses one that a symlink
    leads out of the folder (manifest paths are already checked to be relative, without '..')."""
    path = root / entry.file
    if path.exists() and not path.resolve().is_relative_to(root):
        raise ShardFormatError(str(path), f"resolves to {path.resolve()}, outside the shard set's folder")
    return path


class CacheFullError(OSError):
    """A download that would take a shard cache over its size limit (``--cache-max-gb``)."""


def download(location: Location, entry: ShardEntry, dest: Path, max_bytes: int) -> tuple[int, str]:
    """Stream ``entry`` of a remote set into ``dest``; return (bytes, sha256). Refuses a shard the
    manifest says is larger than ``max_bytes`` before asking for it, and stops as soon as the
    server sends more than the manifest lists; ``dest`` is removed on any failure, so neither
    a manifest nor a server can fill the disk."""
    where = location.name(entry.file)
    if entry.bytes > max_bytes:
        raise CacheFullError(f"{where}: the manifest says {entry.bytes} bytes, more than the {max_bytes} bytes "
                             "a download may take (--cache-max-gb)")
    digest, n = hashlib.sha256(), 0
    try:
        with location.open_remote(entry.file, entry.bytes) as src, open(dest, "wb") as out:
            while chunk := src.read(min(_CHUNK, entry.bytes + 1 - n)):
                n += len(chunk)
                if n > entry.bytes:
                    raise ShardFormatError(where, f"server sends more than the {entry.bytes} bytes the manifest lists")
                digest.update(chunk)
                out.write(chunk)
    except BaseException as exc:
        dest.unlink(missing_ok=True)
        # a connection that breaks midway raises the fsspec backend's own kinds
        if isinstance(exc, Exception) and not isinstance(exc, (ShardFormatError, OSError)):
            raise remote_error(where, exc) from None
        raise
    return n, digest.hexdigest()


def folder_bytes(folder: Path) -> int:
    """Bytes of the files under ``folder`` (0 if there is none)."""
    return sum(os.path.getsize(os.path.join(top, name)) for top, _, names in os.walk(folder) for name in names)


def _marker_fields(key: tuple[str, int, int, int, str]) -> dict[str, object]:
    # what a verified-marker records of the file it vouches for; a rewrite or replacement changes one of them
    return {"file": key[0], "inode": key[1], "size": key[2], "mtime_ns": key[3]}


def _splitmix64(x: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        x = x + np.uint64(0x9E3779B97F4A7C15)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def _seed_key(seed: int, name: str) -> bytes:
    return hashlib.sha256(f"{seed}/{name}".encode()).digest()


def shuffled_order(seed: int, name: str, n: int) -> np.ndarray:
    """A permutation of range(n) that depends only on (seed, name, n): sha256 and splitmix64,
    no library RNG whose stream could change between versions."""
    base = np.uint64(int.from_bytes(_seed_key(seed, name)[:8], "little"))
    with np.errstate(over="ignore"):
        keys = _splitmix64(np.arange(n, dtype=np.uint64) + base)
    return np.argsort(keys, kind="stable")


class ShardSet:
    """Shards and manifest of one built dataset. ``ShardSet.open`` reads the manifest (local
    folder or URL); shards are fetched (remote: downloaded whole into the cache), verified and
    opened lazily, on first use. Picklable (open files are not carried over), so it can go to
    spawned DataLoader workers; each process verifies a shard at most once."""

    def __init__(self, location: Location, manifest: Manifest, cache_dir: Path | None,
                 cache_max_bytes: int = DEFAULT_CACHE_MAX_BYTES) -> None:
        if location.root is None and cache_dir is None:
            raise ValueError(f"{location.text}: a remote shard set needs a cache folder")
        if cache_max_bytes < 1:
            raise ValueError(f"cache_max_bytes is {cache_max_bytes}; it must be >= 1")
        self._location = location
        self.manifest = manifest
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.cache_max_bytes = cache_max_bytes
        self._readers: dict[str, ShardReader] = {}
        self._starts: dict[str, list[int]] = {}

    @classmethod
    def open(cls, location: str | Path, *, cache_dir: Path | None = None,
             cache_max_bytes: int = DEFAULT_CACHE_MAX_BYTES) -> ShardSet:
        """Open the shard set at a local folder or an fsspec URL ("http://host:port/path",
        "s3://bucket/path", "file:///path"). ``cache_dir`` holds downloaded shards and verified
        markers; for a remote set by default ``~/.cache/tofg/shards/<hash of the location>``, for a
        local one none (nothing is written; each process hashes each shard it uses once). The
        cache may hold at most ``cache_max_bytes``: a download that would pass it is refused."""
        loc = Location.parse(location)
        manifest = read_manifest(loc)
        if cache_dir is None and loc.root is None:
            cache_dir = default_cache_dir(loc)
        return cls(loc, manifest, cache_dir, cache_max_bytes)

    @property
    def location(self) -> str:
        """The folder or URL the set was opened from."""
        return self._location.text

    @property
    def splits(self) -> tuple[str, ...]:
        """Split names, sorted."""
        return self.manifest.splits

    def shards(self, split: str) -> tuple[ShardEntry, ...]:
        """The shards of ``split`` in manifest order."""
        return self.manifest.split_shards(split)

    def __len__(self, split: str | None = None) -> int:
        """Samples in ``split`` (``set.__len__("train")``), or in all splits (``len(set)``)."""
        shards = self.manifest.shards if split is None else self.shards(split)
        return sum(s.samples for s in shards)

    def partition(self, split: str, *, rank: int = 0, world_size: int = 1, worker: int = 0, num_workers: int = 1,
                  shuffle_seed: int | None = None) -> tuple[ShardEntry, ...]:
        """The shards that (``rank``, ``worker``) reads: slot rank * num_workers + worker takes
        every (world_size * num_workers)-th shard, so slots are disjoint and together cover the
        split (a slot gets none when there are fewer shards than slots). With ``shuffle_seed``
        the shard order is first permuted by it; every rank must pass the same seed."""
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} is not in [0, world_size={world_size})")
        if not 0 <= worker < num_workers:
            raise ValueError(f"worker {worker} is not in [0, num_workers={num_workers})")
        shards = self.shards(split)
        if shuffle_seed is not None:
            shards = tuple(sorted(shards, key=lambda s: _seed_key(shuffle_seed, s.file)))
        return shards[rank * num_workers + worker::world_size * num_workers]

    def samples(self, split: str, *, rank: int = 0, world_size: int = 1, worker: int = 0, num_workers: int = 1,
                shuffle_seed: int | None = None, transform: Transform | None = None) -> Iterator[dict[str, np.ndarray]]:
        """Stream the samples of this (rank, worker)'s shards (``partition``). Without
        ``shuffle_seed``: manifest order, each shard read sequentially in large chunks. With it:
        shard order and the order inside each shard permuted deterministically by the seed (pass
        a different seed per epoch, the same on every rank). ``transform``: as in
        ``ShardReader.read``."""
        shards = self.partition(split, rank=rank, world_size=world_size, worker=worker, num_workers=num_workers,
                                shuffle_seed=shuffle_seed)  # here, not in the generator: bad arguments fail now

        def stream() -> Iterator[dict[str, np.ndarray]]:
            for entry in shards:
                reader = self.reader(entry)
                if shuffle_seed is None:
                    yield from reader.stream(transform)
                else:
                    for i in shuffled_order(shuffle_seed, entry.file, len(reader)):
                        yield reader.read(int(i), transform)

        return stream()

    def get(self, split: str, index: int, transform: Transform | None = None) -> dict[str, np.ndarray]:
        """Sample ``index`` of ``split``, counting through its shards in manifest order
        (``transform``: as in ``ShardReader.read``)."""
        shards = self.shards(split)
        starts = self._starts.get(split)
        if starts is None:
            starts = self._starts[split] = [0]
            for s in shards[:-1]:
                starts.append(starts[-1] + s.samples)
        total = starts[-1] + shards[-1].samples
        if not 0 <= index < total:
            raise IndexError(f"sample {index} out of range: split {split!r} holds {total}")
        k = bisect.bisect_right(starts, index) - 1  # the last shard starting at or before index: skips empty ones
        return self.reader(shards[k]).read(index - starts[k], transform)

    def reader(self, entry: ShardEntry) -> ShardReader:
        """The open reader of ``entry``, fetched and verified on first use."""
        reader = self._readers.get(entry.file)
        if reader is None:
            path = self.fetch(entry)
            try:
                # fetch verified the whole file's sha256: the frames' crc32s would check the same bytes again
                reader = ShardReader(path, check_frames=False)
                if len(reader) != entry.samples:
                    reader.close()
                    raise ShardFormatError(self._location.name(entry.file),
                                           f"holds {len(reader)} samples, the manifest says {entry.samples}")
            except ShardFormatError:
                if self._location.root is None:  # a download refused as not a shard is not kept
                    path.unlink(missing_ok=True)
                    marker = self._marker(entry)
                    if marker is not None:
                        marker.unlink(missing_ok=True)
                raise
            self._readers[entry.file] = reader
        return reader

    def verified_samples(self, entry: ShardEntry) -> int:
        """The sample count of ``entry`` read from the shard itself (fetched and verified now if
        need be), never the manifest's claim alone: what anything sized by a count must use."""
        return len(self.reader(entry))

    def fetch(self, entry: ShardEntry) -> Path:
        """A local path of ``entry`` whose content matches the manifest's sha256: the file itself
        for a local set, the cached copy (downloaded now if missing or damaged) for a remote one."""
        where = self._location.name(entry.file)
        if self._location.root is not None:
            path = local_shard_path(self._location.root, entry)
            if not path.exists():
                raise FileNotFoundError(f"{path}: listed in the manifest, missing")
            self._verify(path, entry, where)
            return path
        assert self.cache_dir is not None  # __init__ requires one for a remote set
        path = self.cached_path(entry)
        if path.exists():
            try:
                self._verify(path, entry, where)
                return path
            except ShardFormatError:  # a damaged cached copy: fetch it again
                path.unlink()
        room = self.cache_max_bytes - folder_bytes(self.cache_dir)
        if entry.bytes > room:
            raise CacheFullError(f"{where}: its {entry.bytes} bytes would take the cache {self.cache_dir} over "
                                 f"its limit of {self.cache_max_bytes} bytes ({max(room, 0)} left); raise "
                                 "--cache-max-gb or remove old shards from it")
        with atomic_output(path) as tmp:
            size, digest = download(self._location, entry, tmp, room)
            if size != entry.bytes:
                raise ShardFormatError(where, f"server sent {size} bytes, the manifest says {entry.bytes}; "
                                              "nothing cached")
            if digest != entry.sha256:
                raise ShardFormatError(where, f"sha256 mismatch: the manifest says {entry.sha256}, the server sent "
                                              f"{digest}; nothing cached")
        self._remember(path, entry)
        return path

    def cached_path(self, entry: ShardEntry) -> Path:
        """Where the cache of a remote set keeps the download of ``entry``."""
        assert self.cache_dir is not None
        return self.cache_dir / DOWNLOADS_DIR / entry.file

    def _marker(self, entry: ShardEntry) -> Path | None:
        return None if self.cache_dir is None else self.cache_dir / _MARKERS / f"{entry.sha256}.json"

    def _verify(self, path: Path, entry: ShardEntry, where: str) -> None:
        # cheap checks first: size, then this process's memo, then the marker of an earlier process
        st = os.stat(path)
        if st.st_size != entry.bytes:
            raise ShardFormatError(where, f"file is {st.st_size} bytes, the manifest says {entry.bytes}")
        key = (os.path.realpath(path), st.st_ino, st.st_size, st.st_mtime_ns, entry.sha256)
        if key in _VERIFIED:
            return
        marker = self._marker(entry)
        try:
            marked = None if marker is None else json.loads(marker.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            marked = None
        if marked == _marker_fields(key):
            _VERIFIED.add(key)
            return
        digest = sha256_file(path)
        if digest != entry.sha256:
            raise ShardFormatError(where, f"sha256 mismatch: the manifest says {entry.sha256}, the file has {digest}")
        self._remember(path, entry)

    def _remember(self, path: Path, entry: ShardEntry) -> None:
        st = os.stat(path)
        key = (os.path.realpath(path), st.st_ino, st.st_size, st.st_mtime_ns, entry.sha256)
        _VERIFIED.add(key)
        marker = self._marker(entry)
        if marker is None:  # a local set opened without a cache folder: nothing is written
            return
        try:
            write_text_atomic(marker, json_text(_marker_fields(key), sort_keys=True))
        except OSError:  # a read-only cache only costs re-hashing in the next process
            pass

    def close(self) -> None:
        """Close the open shard files (the set can still be used: they reopen on demand)."""
        for reader in self._readers.values():
            reader.close()
        self._readers.clear()

    def __enter__(self) -> ShardSet:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __getstate__(self) -> dict:
        return {"location": self._location, "manifest": self.manifest, "cache_dir": self.cache_dir,
                "cache_max_bytes": self.cache_max_bytes}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["location"], state["manifest"], state["cache_dir"], state["cache_max_bytes"])
