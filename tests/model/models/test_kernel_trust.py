"""Nothing loads code we did not build (issue 25, case 2): the fused edge kernel is loaded only from a
private folder, only the file its build recorded, only with the recorded sha256. The three ways in
that were found: a library planted in the kernel folder, a remote shard set that lists the kernel's
name as a shard downloaded into a --cache-dir holding the kernel folder, and ``TOFG_KERNEL_DIR=""``
(a bare name, which ``LD_LIBRARY_PATH`` would resolve)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from tests.shards import write_set
from tests.shards.test_shard_set import Server
from tofg_data.shards import Manifest, ShardEntry, ShardFormatError, ShardSet, write_manifest
from tofg_data.shards.shard_set import DOWNLOADS_DIR
from tofg_model.models import edge_kernel, graph_layer
from tofg_model.models.graph_layer import use_fused_kernel

pytestmark = pytest.mark.skipif(shutil.which(os.environ.get("CC") or "cc") is None, reason="no C compiler")

# a library whose loading alone runs code: its constructor leaves a file
PLANT = '#include <stdio.h>\n__attribute__((constructor)) static void run(void) { fopen(MARK, "w"); }\n'


@pytest.fixture
def kernels(monkeypatch, tmp_path):
    """A fresh private kernel folder (and the fallback warning not yet given)."""
    folder = tmp_path / "tofg" / "kernels"
    monkeypatch.setenv("TOFG_KERNEL_DIR", str(folder))
    monkeypatch.setattr(graph_layer, "_warned_fallback", False)
    edge_kernel._library.cache_clear()
    yield folder
    edge_kernel._library.cache_clear()


def planted_library(path: Path, mark: Path) -> bytes:
    """Compile a library that creates ``mark`` when loaded, to ``path``; return its bytes."""
    source = path.with_suffix(".c")
    source.write_text(PLANT)
    subprocess.run([os.environ.get("CC") or "cc", "-shared", "-fPIC", f'-DMARK="{mark}"', "-o", str(path),
                    str(source)], check=True)
    source.unlink()
    return path.read_bytes()


def record(folder: Path) -> dict:
    (sidecar,) = folder.glob("edge_kernel-*.json")
    return json.loads(sidecar.read_text())


def reload() -> bool:
    edge_kernel._library.cache_clear()
    return edge_kernel.available()


def test_a_build_is_recorded_by_sha256_in_a_private_folder(kernels):
    assert edge_kernel.available(), edge_kernel.unavailable_reason()
    key = edge_kernel.kernel_key(edge_kernel._compiler())
    saved = record(kernels)
    assert sorted(p.name for p in kernels.iterdir()) == sorted([f"edge_kernel-{key}.json", saved["file"]])
    library = kernels / saved["file"]
    assert saved["sha256"] == hashlib.sha256(library.read_bytes()).hexdigest()
    assert saved["bytes"] == library.stat().st_size
    assert oct(kernels.stat().st_mode & 0o777) == "0o700"
    # loaded by the descriptor of the very file that was checked, never a bare name
    assert edge_kernel._library()._name.startswith("/proc/self/fd/")
    assert reload() and record(kernels) == saved  # a second process loads the same build


def test_a_planted_library_is_never_loaded(kernels, tmp_path):
    assert edge_kernel.available()
    key = edge_kernel.kernel_key(edge_kernel._compiler())
    mark = tmp_path / "ran"
    # at the name the kernel had before it was recorded: nothing loads a file by its name
    planted_library(kernels / f"edge_kernel-{key}.so", mark)
    assert reload() and not mark.exists()
    # over the recorded library itself, padded to its size: its sha256 differs, so a fresh one is built and loaded
    first = record(kernels)
    library = kernels / first["file"]
    library.write_bytes(planted_library(tmp_path / "plant.so", mark).ljust(first["bytes"], b"\0"))
    with pytest.warns(UserWarning, match=r"fused edge kernel: .*edge_kernel-.*\.so is sha256 [0-9a-f]{64}, the "
                                         r"build recorded [0-9a-f]{64}; not loaded, building it again"):
        assert reload()
    assert not mark.exists()
    again = record(kernels)
    assert again["file"] != first["file"]
    assert hashlib.sha256((kernels / again["file"]).read_bytes()).hexdigest() == again["sha256"]


def test_a_folder_others_may_write_or_own_loads_nothing_and_fused_says_why(kernels):
    assert edge_kernel.available()
    kernels.chmod(0o777)
    assert not reload()
    reason = edge_kernel.unavailable_reason()
    assert reason == f"the kernel folder {kernels} is writable by others (mode 777); nothing in it is loaded"
    h = torch.zeros(2, 4)
    with pytest.warns(UserWarning, match="writable by others"):
        assert not use_fused_kernel("auto", h)
    with pytest.raises(RuntimeError, match=r"edge_kernel 'fused': the kernel folder .* is writable by others"):
        use_fused_kernel("fused", h)
    kernels.chmod(0o700)
    if os.getuid() == 0:  # only root can give the folder away
        os.chown(kernels, 4242, -1)
        assert not reload()
        assert edge_kernel.unavailable_reason() == (f"the kernel folder {kernels} is owned by uid 4242, not this "
                                                    f"user (0); nothing in it is loaded")
        os.chown(kernels, 0, -1)
    assert reload()


def test_an_empty_or_relative_kernel_dir_is_never_a_bare_name(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("TOFG_KERNEL_DIR", "")
    assert edge_kernel.kernel_dir() == tmp_path / "xdg" / "tofg" / "kernels"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TOFG_KERNEL_DIR", "rel")
    assert edge_kernel.kernel_dir() == tmp_path / "rel"
    monkeypatch.setenv("TOFG_KERNEL_DIR", "")
    edge_kernel._library.cache_clear()
    try:
        assert edge_kernel.available(), edge_kernel.unavailable_reason()
        assert (tmp_path / "xdg" / "tofg" / "kernels").is_dir()
        assert edge_kernel._library()._name.startswith("/")
    finally:
        edge_kernel._library.cache_clear()


def test_a_kernel_folder_inside_shard_downloads_is_refused(monkeypatch, tmp_path):
    folder = tmp_path / "cache" / DOWNLOADS_DIR / "kernels"
    monkeypatch.setenv("TOFG_KERNEL_DIR", str(folder))
    edge_kernel._library.cache_clear()
    try:
        assert not edge_kernel.available()
        assert edge_kernel.unavailable_reason() == (f"{folder} is inside a shard cache's downloads ({DOWNLOADS_DIR}/); "
                                                    "set TOFG_KERNEL_DIR elsewhere")
    finally:
        edge_kernel._library.cache_clear()


def test_a_shard_set_cannot_place_a_library_where_the_kernel_loader_looks(kernels, tmp_path):
    """The set lists the planted library as a shard under the kernel's file name (its sha256 right);
    the cache is the folder that holds the kernel folder."""
    key = edge_kernel.kernel_key(edge_kernel._compiler())
    mark = tmp_path / "ran"
    www = tmp_path / "www" / "set"
    manifest = write_set(www, {"train": [2]})
    name = f"kernels/edge_kernel-{key}.so"
    (www / "kernels").mkdir()
    data = planted_library(www / name, mark)
    planted = ShardEntry(name, "train", 1, len(data), hashlib.sha256(data).hexdigest())
    write_manifest(www, Manifest.create(config=manifest.config, code_version="test", shards=(planted,),
                                        sources=manifest.sources))
    server = Server(tmp_path / "www")
    try:
        shard_set = ShardSet.open(server.url, cache_dir=kernels.parent)
        with pytest.raises(ShardFormatError, match="not a TOFG shard"):
            shard_set.get("train", 0)
    finally:
        server.close()
    assert not (kernels / f"edge_kernel-{key}.so").exists()
    assert not (kernels.parent / DOWNLOADS_DIR / name).exists()  # refused as not a shard: not kept either
    assert not list((kernels.parent / ".verified").glob("*.json"))
    assert edge_kernel.available() and not mark.exists()
