"""ShardSet: splits, lengths, random access, rank/worker partition, deterministic shuffling,
verification before first use (memo and markers), local and over HTTP from a loopback server
with a cache; verify_shards."""

from __future__ import annotations

import functools
import hashlib
import os
import http.server
import pickle
import threading
from pathlib import Path

import numpy as np
import pytest

from tests.shards import sample, write_set
from tofg_data.shards import (Manifest, ShardEntry, ShardFormatError, ShardReader, ShardSet, ShardWriter,
                              verify_shards, write_manifest)
from tofg_data.shards import shard_set as shard_set_module
from tofg_data.shards.shard_set import DOWNLOADS_DIR

LAYOUT = {"train": [4, 3, 5, 2, 0, 6], "val": [3]}  # 20 train samples in 6 shards, one of them empty


@pytest.fixture(autouse=True)
def fresh_process(monkeypatch):
    """Each test starts as a new process would: nothing verified in memory yet."""
    monkeypatch.setattr(shard_set_module, "_VERIFIED", set())


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("set")
    write_set(root, LAYOUT)
    return root


def ids(samples) -> list[int]:
    return [int(s["id"]) for s in samples]


def count_hashes(monkeypatch) -> list[Path]:
    hashed: list[Path] = []
    real = shard_set_module.sha256_file

    def counting(path):
        hashed.append(Path(path))
        return real(path)

    monkeypatch.setattr(shard_set_module, "sha256_file", counting)
    return hashed


def test_splits_lengths_and_random_access(built, tmp_path):
    with ShardSet.open(built, cache_dir=tmp_path) as ss:
        assert ss.splits == ("train", "val") and ss.location == str(built.resolve())
        assert (len(ss), ss.__len__("train"), ss.__len__("val")) == (23, 20, 3)
        assert [int(ss.get("train", i)["id"]) for i in range(20)] == list(range(20))
        assert ids(ss.samples("val")) == [0, 1, 2]
        assert ss.get("train", 12)["node_features"].tobytes() == sample(12)["node_features"].tobytes()
        with pytest.raises(IndexError, match="sample 20 out of range: split 'train' holds 20"):
            ss.get("train", 20)
        with pytest.raises(KeyError, match=r"no split 'test' in this shard set \(splits: train, val\)"):
            ss.samples("test")


def test_partition_is_disjoint_deterministic_and_complete(built, tmp_path):
    ss = ShardSet.open(built, cache_dir=tmp_path)
    files = [s.file.split("/")[1][6:11] for s in ss.partition("train", rank=1, world_size=2, worker=0, num_workers=2)]
    assert files == ["00002"]  # slot 2 of 4 takes shards 2, 6, ...
    slots = [ids(ss.samples("train", rank=r, world_size=2, worker=w, num_workers=2))
             for r in range(2) for w in range(2)]
    assert slots == [[0, 1, 2, 3], [4, 5, 6, 14, 15, 16, 17, 18, 19], [7, 8, 9, 10, 11], [12, 13]]
    for seed in (0, 1):
        shuffled = [ids(ss.samples("train", rank=r, world_size=2, worker=w, num_workers=2, shuffle_seed=seed))
                    for r in range(2) for w in range(2)]
        assert sorted(sum(shuffled, [])) == list(range(20))
        assert shuffled == [ids(ss.samples("train", rank=r, world_size=2, worker=w, num_workers=2, shuffle_seed=seed))
                            for r in range(2) for w in range(2)]
    epoch0, epoch1 = ids(ss.samples("train", shuffle_seed=0)), ids(ss.samples("train", shuffle_seed=1))
    assert epoch0 != epoch1 and epoch0 != list(range(20)) and sorted(epoch0) == sorted(epoch1) == list(range(20))
    # shuffled within shards too: shard 5 (ids 14..19) in the order shuffled_order gives it
    order = shard_set_module.shuffled_order(0, "train/shard-00005.tofg", 6)
    assert [i for i in epoch0 if i >= 14] == [14 + int(k) for k in order] == [17, 16, 14, 15, 18, 19]
    with pytest.raises(ValueError, match=r"rank 2 is not in \[0, world_size=2\)"):
        ss.samples("train", rank=2, world_size=2)
    with pytest.raises(ValueError, match=r"worker -1 is not in \[0, num_workers=1\)"):
        ss.partition("train", worker=-1)


def test_shuffled_order_follows_the_spec_exactly():
    # README: keys splitmix64(base + i) mod 2**64, base = first 8 bytes (little-endian) of
    # sha256("<seed>/<file>"); order = indices by ascending key. Pure-Python ints here, not numpy.
    mask = (1 << 64) - 1

    def splitmix64(x: int) -> int:
        x = (x + 0x9E3779B97F4A7C15) & mask
        x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & mask
        x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & mask
        return x ^ (x >> 31)

    for seed, name, n in [(7, "train/shard-00000.tofg", 8), (123, "a.tofg", 1000), (0, "x", 0)]:
        base = int.from_bytes(hashlib.sha256(f"{seed}/{name}".encode()).digest()[:8], "little")
        assert shard_set_module.shuffled_order(seed, name, n).tolist() == \
            sorted(range(n), key=lambda i: splitmix64((base + i) & mask))
    assert shard_set_module.shuffled_order(7, "train/shard-00000.tofg", 8).tolist() == [7, 1, 0, 6, 5, 4, 3, 2]


def test_each_shard_hashed_once_per_process_then_by_marker(built, tmp_path, monkeypatch):
    hashed = count_hashes(monkeypatch)
    ss = ShardSet.open(built, cache_dir=tmp_path)
    assert ids(ss.samples("train")) == list(range(20))
    assert ids(ss.samples("train")) == list(range(20))
    assert len(hashed) == 6 and len(list((tmp_path / ".verified").iterdir())) == 6
    ShardSet.open(built, cache_dir=tmp_path).get("train", 0)
    assert len(hashed) == 6  # same process: remembered
    monkeypatch.setattr(shard_set_module, "_VERIFIED", set())
    assert ids(ShardSet.open(built, cache_dir=tmp_path).samples("train")) == list(range(20))
    assert len(hashed) == 6  # next process: the markers, size and mtime match


def test_pickled_set_reopens_its_shards(built, tmp_path):
    ss = ShardSet.open(built, cache_dir=tmp_path)
    ss.get("train", 3)
    again = pickle.loads(pickle.dumps(ss))
    assert again.manifest == ss.manifest and ids(again.samples("val")) == [0, 1, 2]


def test_modified_local_shard_refused_naming_it(tmp_path):
    root = tmp_path / "set"
    write_set(root, {"train": [3]})
    path = root / "train" / "shard-00000.tofg"
    data = bytearray(path.read_bytes())
    data[-5] ^= 0x40
    path.write_bytes(data)
    with pytest.raises(ShardFormatError, match=rf"{path}: sha256 mismatch: the manifest says [0-9a-f]{{64}}, the file"):
        ShardSet.open(root, cache_dir=tmp_path / "c").get("train", 0)
    path.write_bytes(data + b"x")
    with pytest.raises(ShardFormatError,
                       match=rf"{path}: file is {len(data) + 1} bytes, the manifest says {len(data)}"):
        next(ShardSet.open(root, cache_dir=tmp_path / "c").samples("train"))
    path.unlink()
    with pytest.raises(FileNotFoundError, match=rf"{path}: listed in the manifest, missing"):
        ShardSet.open(root, cache_dir=tmp_path / "c").get("train", 0)


def test_symlink_out_of_the_folder_refused(tmp_path):
    root = tmp_path / "set"
    write_set(root, {"train": [2]})
    inside = root / "train" / "shard-00000.tofg"
    outside = tmp_path / "elsewhere.tofg"
    inside.rename(outside)
    inside.symlink_to(outside)
    with pytest.raises(ShardFormatError, match=rf"{inside}: resolves to {outside}, outside the shard set's folder"):
        ShardSet.open(root, cache_dir=tmp_path / "c").get("train", 0)


def test_sample_count_must_match_the_manifest(tmp_path):
    root = tmp_path / "set"
    write_set(root, {"train": [2]})
    write_set(tmp_path / "other", {"train": [3]})
    (root / "train" / "shard-00000.tofg").write_bytes((tmp_path / "other" / "train" / "shard-00000.tofg").read_bytes())
    text = (tmp_path / "other" / "manifest.json").read_text().replace('"samples": 3', '"samples": 2')
    (root / "manifest.json").write_text(text)
    with pytest.raises(ShardFormatError, match=r"shard-00000\.tofg: holds 3 samples, the manifest says 2"):
        ShardSet.open(root, cache_dir=tmp_path / "c").get("train", 0)


class Server:
    """A loopback HTTP server (random port, own thread) over a folder; records the paths it serves."""

    def __init__(self, root: Path) -> None:
        self.requests: list[str] = []
        log = self.requests

        class Handler(http.server.SimpleHTTPRequestHandler):
            def log_message(self, *args) -> None:
                log.append(f"{self.command} {self.path}")

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(root)))
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/set"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def gets(self, suffix: str) -> int:
        return sum(1 for r in self.requests if r.startswith("GET") and r.endswith(suffix))

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def served(tmp_path):
    root = tmp_path / "www"
    write_set(root / "set", LAYOUT)
    server = Server(root)
    yield root / "set", server
    server.close()


def test_http_read_cache_hit_on_second_open(served, tmp_path):
    root, server = served
    cache = tmp_path / "cache"
    ss = ShardSet.open(server.url, cache_dir=cache)
    assert ss.location == server.url and ss.manifest == ShardSet.open(root, cache_dir=tmp_path / "l").manifest
    assert ids(ss.samples("train", shuffle_seed=3)) == ids(ShardSet.open(root, cache_dir=tmp_path / "l")
                                                           .samples("train", shuffle_seed=3))
    assert int(ss.get("val", 2)["id"]) == 2
    assert server.gets(".tofg") == 7
    assert (cache / DOWNLOADS_DIR / "train" / "shard-00003.tofg").read_bytes() == \
        (root / "train" / "shard-00003.tofg").read_bytes()
    shard_set_module._VERIFIED.clear()  # as a new process would
    again = ShardSet.open(server.url + "/", cache_dir=cache)
    assert ids(again.samples("train")) == list(range(20))
    assert server.gets(".tofg") == 7 and server.gets("manifest.json") == 2


def test_http_checksum_mismatch_refused_and_nothing_cached(served, tmp_path):
    root, server = served
    path = root / "train" / "shard-00001.tofg"
    data = bytearray(path.read_bytes())
    data[100] ^= 1
    path.write_bytes(data)
    ss = ShardSet.open(server.url, cache_dir=tmp_path / "cache")
    assert int(ss.get("train", 0)["id"]) == 0
    with pytest.raises(ShardFormatError, match=rf"{server.url}/train/shard-00001\.tofg: sha256 mismatch: the manifest "
                                               r"says [0-9a-f]{64}, the server sent [0-9a-f]{64}; nothing cached"):
        ss.get("train", 4)
    assert sorted(p.name for p in (tmp_path / "cache" / DOWNLOADS_DIR / "train").iterdir()) == ["shard-00000.tofg"]
    path.write_bytes(data + b"more")
    with pytest.raises(ShardFormatError, match=r"shard-00001\.tofg: server sends more than the \d+ bytes the manifest"):
        ss.get("train", 4)
    assert sorted(p.name for p in (tmp_path / "cache" / DOWNLOADS_DIR / "train").iterdir()) == ["shard-00000.tofg"]


def test_damaged_cached_copy_is_fetched_again(served, tmp_path):
    root, server = served
    cache = tmp_path / "cache"
    ShardSet.open(server.url, cache_dir=cache).get("val", 0)
    cached = cache / DOWNLOADS_DIR / "val" / "shard-00000.tofg"
    cached.write_bytes(cached.read_bytes()[::-1])  # same size; and a new mtime (set: timestamps are coarse)
    os.utime(cached, ns=(1, 1))
    shard_set_module._VERIFIED.clear()
    assert ids(ShardSet.open(server.url, cache_dir=cache).samples("val")) == [0, 1, 2]
    assert server.gets("val/shard-00000.tofg") == 2
    assert cached.read_bytes() == (root / "val" / "shard-00000.tofg").read_bytes()


def test_verify_reports_every_problem_by_shard_and_sample(served, tmp_path):
    root, server = served
    report = verify_shards(root)
    assert (report.ok, report.shards, report.samples) == (True, 7, 23) and verify_shards(server.url).ok
    assert str(report) == f"{root.resolve()}: 7 shards, 23 samples decoded, ok"
    entry = ShardSet.open(root, cache_dir=tmp_path / "c").shards("train")[2]
    damaged = root / entry.file
    with ShardReader(damaged) as r:
        start = int(r._offsets[3])
    data = bytearray(damaged.read_bytes())
    data[start + 20] ^= 0xFF  # inside sample 3's frame
    damaged.write_bytes(data)
    (root / "val" / "shard-00000.tofg").unlink()
    for location in (root, server.url):
        report = verify_shards(location)
        assert (report.ok, report.samples) == (False, 23 - 1 - 3)
        problems = [str(p) for p in report.problems]
        assert problems[0] == (f"train/shard-00002.tofg: sha256 mismatch: the manifest says {entry.sha256}, the file "
                               f"has {shard_set_module.sha256_file(damaged)}")
        assert problems[1].startswith("train/shard-00002.tofg: sample 3: frame checksum mismatch (index says crc32 ")
        assert problems[1].endswith("): corrupt") and report.problems[1].sample == 3
        assert problems[2] == "val/shard-00000.tofg: listed in the manifest, missing" if location == root else \
            problems[2].startswith("val/shard-00000.tofg: cannot be read (")
        assert len(problems) == 3
    (root / "manifest.json").write_text("{}")
    assert [str(p) for p in verify_shards(root).problems] == ["manifest.json: format is None, not 'tofg-shards'"]


def test_frame_larger_than_the_read_chunk_over_http(tmp_path):
    root = tmp_path / "www" / "set"
    big = {"x": np.random.default_rng(0).standard_normal((600, 600)).astype(np.float32)}  # 1.4 MB > READ_CHUNK
    with ShardWriter(root / "s.tofg") as w:
        w.add(big)
        w.add(sample(1))
    info = w.close()
    write_manifest(root, Manifest.create(config={}, code_version="t", sources={},
                                         shards=[ShardEntry(info.file, "train", 2, info.bytes, info.sha256)]))
    server = Server(tmp_path / "www")
    try:
        got = list(ShardSet.open(server.url, cache_dir=tmp_path / "c").samples("train"))
    finally:
        server.close()
    assert got[0]["x"].tobytes() == big["x"].tobytes() and int(got[1]["id"]) == 1


class EndlessHandler(http.server.BaseHTTPRequestHandler):
    """Serves the manifest it is given, and for any other path zeros without end (no length)."""

    manifest = b""
    sent: list[int] = []

    def log_message(self, *args) -> None:
        pass

    def do_GET(self) -> None:
        self.send_response(200)
        self.end_headers()
        if self.path.endswith("manifest.json"):
            self.wfile.write(self.manifest)
            return
        chunk, n = bytes(1 << 20), 0
        try:
            while n < 200 << 20:  # a bound only so that the test cannot hang
                self.wfile.write(chunk)
                n += len(chunk)
        except OSError:  # the client stopped reading
            pass
        self.sent.append(n)


@pytest.fixture
def endless(tmp_path):
    """A server whose manifest lists one 1 MB train shard, and that streams 200 MB for it."""
    root = tmp_path / "honest"
    write_set(root, {"train": [2]})
    text = (root / "manifest.json").read_text()
    entry = ShardSet.open(root).shards("train")[0]
    handler = type("Handler", (EndlessHandler,), {"manifest": text.replace(f'"bytes": {entry.bytes}',
                                                                            f'"bytes": {1 << 20}').encode(),
                                                  "sent": []})
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}/set", handler
    httpd.shutdown()
    httpd.server_close()


def test_a_download_stops_at_the_manifests_size_and_leaves_nothing(endless, tmp_path):
    """Issue 16 case 3: a server streaming without end is cut off after the listed size, and the
    partial file is deleted."""
    url, handler = endless
    cache = tmp_path / "cache"
    with pytest.raises(ShardFormatError, match=r"server sends more than the 1048576 bytes the manifest lists"):
        ShardSet.open(url, cache_dir=cache).get("train", 0)
    assert shard_set_module.folder_bytes(cache) == 0 and not list(cache.rglob("*.tofg*"))
    report = verify_shards(url)
    assert not report.ok and "server sends more than the 1048576 bytes" in report.problems[0].reason


def test_a_download_larger_than_the_cache_limit_is_not_started(endless, tmp_path):
    url, handler = endless
    cache = tmp_path / "cache"
    with pytest.raises(shard_set_module.CacheFullError, match=r"shard-00000\.tofg: its 1048576 bytes would take the "
                                                              r"cache .* over its limit of 1000000 bytes"):
        ShardSet.open(url, cache_dir=cache, cache_max_bytes=10**6).get("train", 0)
    report = verify_shards(url, max_download_bytes=10**6)
    assert "more than the 1000000 bytes a download may take" in report.problems[0].reason
    assert handler.sent == [] and shard_set_module.folder_bytes(cache) == 0


def test_the_cache_limit_counts_what_the_cache_holds(served, tmp_path):
    root, server = served
    cache = tmp_path / "cache"
    entries = ShardSet.open(root).shards("train")
    limit = entries[0].bytes + entries[1].bytes + 400  # and two verified markers of about 170 bytes
    ss = ShardSet.open(server.url, cache_dir=cache, cache_max_bytes=limit)
    assert ids(ss.samples("train", worker=0, num_workers=6)) == [0, 1, 2, 3]
    assert ids(ss.samples("train", worker=1, num_workers=6)) == [4, 5, 6]
    with pytest.raises(shard_set_module.CacheFullError, match=r"remove old shards from it"):
        list(ss.samples("train", worker=2, num_workers=6))
    assert shard_set_module.folder_bytes(cache) <= limit
    assert pickle.loads(pickle.dumps(ss)).cache_max_bytes == limit


def test_a_local_set_writes_nothing_outside_itself(built, tmp_path, monkeypatch):
    """Reading a local folder (no cache folder given) writes no cache or marker anywhere."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    before = sorted(p.relative_to(built) for p in built.rglob("*"))
    with ShardSet.open(built) as ss:
        assert ss.cache_dir is None and len(ids(ss.samples("train"))) == 20
    assert not (tmp_path / "home").exists() and not (tmp_path / "xdg").exists()
    assert sorted(p.relative_to(built) for p in built.rglob("*")) == before
