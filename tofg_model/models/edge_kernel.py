"""The fused CPU kernel of the graph layer's per-edge part (``edge_kernel.c``), compiled on first use
and called through ctypes.

``s_i = sum_{j -> i} relu(layer_norm(a_i + c_j (+ t_type)))`` and its backward run in one pass over
each receiver's edges (and, for the sender gradient, each sender's), with edges grouped once per batch
(``EdgeGroups``). Per edge only the LayerNorm's mean and 1 / std are kept for the backward (8 bytes
in float32, against the 512 of an edge row), so the layer moves node-sized rows only; the torch form
materialises six (E, D) tensors per layer on the way. Every output row is summed by one call in
edge order, and per-block partials are reduced in block order, so the results are the same
for any number of threads and bit-identical run to run.

Threads: the rows are split into as many ranges as torch has intra-op threads, balanced by edge count,
and the ranges run on a thread pool; ctypes releases the GIL during each call.

Compilation: ``$CC`` (else ``cc``) with ``-O3 -march=native``, about a second, into
``$TOFG_KERNEL_DIR`` (default, also when it is empty: ``$XDG_CACHE_HOME/tofg/kernels``, else
``~/.cache/tofg/kernels``), one build per source, flags, compiler and CPU (the key), so a home folder
shared by different machines is safe. When no compiler works, ``available()`` is False with the
reason in ``unavailable_reason()``, and the layer falls back to the torch form (same results to float
rounding).

Only code built here is loaded. The folder must be private: a real folder (made 0700) owned by this
user and writable by no one else, not inside a shard cache's downloads, checked on every load. A
build records the sha256 of the library it wrote in a sidecar, ``edge_kernel-<key>.json``, written
atomically beside it once the library is in place, which names the library (a fresh random name
per build). A load opens the library that the sidecar names, checks that it is a regular file owned
by this user, writable by no one else, of the recorded size and sha256, and has ctypes load that
same open file (``/proc/self/fd/N``: what was checked is what is loaded; always an absolute path,
never a bare name that ``LD_LIBRARY_PATH`` would resolve). A file at any other name is never loaded;
a library that fails the checks is rebuilt into a fresh name, with a warning; a folder that is not
private makes the kernel unavailable (the torch form, with a warning; ``"fused"`` refuses, saying
why)."""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import platform
import re
import secrets
import shutil
import stat
import subprocess
import tempfile
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from tofg_data.atomic_files import json_text, write_text_atomic
from tofg_data.shards.shard_set import DOWNLOADS_DIR

SOURCE = Path(__file__).with_name("edge_kernel.c")
FLAGS = ("-O3", "-march=native", "-fopenmp-simd", "-fPIC", "-shared", "-std=c11")
# receivers per partial-sum block of the backward: small enough to balance two threads on one
# sample, large enough that the (blocks, D) partials stay a sliver of the node tensors
BLOCK = 256
# below this many edges one call on the calling thread beats handing work to the pool
PARALLEL_MIN_EDGES = 4096
DTYPES = {torch.float32: "f32", torch.float64: "f64"}


@dataclass(frozen=True)
class EdgeGroups:
    """A batch's edges grouped by receiver and by sender (CSR), built once and shared by every layer.

    ``by_dst_ptr`` (N + 1,): receiver i's edges are positions ``by_dst_ptr[i]:by_dst_ptr[i + 1]`` of
    ``by_dst_src`` / ``by_dst_type``, in their original order; likewise ``by_src_*`` per sender, and
    ``by_src_dst_pos`` gives each of those edges' position in receiver order."""

    num_nodes: int
    by_dst_ptr: Tensor
    by_dst_src: Tensor
    by_dst_type: Tensor
    by_src_ptr: Tensor
    by_src_dst: Tensor
    by_src_type: Tensor
    by_src_dst_pos: Tensor

    @property
    def num_edges(self) -> int:
        return int(self.by_dst_src.shape[0])

    def in_degree(self) -> Tensor:
        return self.by_dst_ptr[1:] - self.by_dst_ptr[:-1]


def group_edges(edge_index: Tensor, edge_type: Tensor, num_nodes: int) -> EdgeGroups:
    """``EdgeGroups`` of ``edge_index`` (2, E) src -> dst; stable sorts, so ties keep edge order.
    Indices outside [0, num_nodes) are refused here: the kernel does not check them."""
    # the kernel reads int64 indices
    edge_index, edge_type = edge_index.to(torch.int64), edge_type.to(torch.int64)
    src, dst = edge_index[0].contiguous(), edge_index[1].contiguous()
    if edge_index.numel() and (int(edge_index.min()) < 0 or int(edge_index.max()) >= num_nodes):
        raise ValueError(f"edge index outside [0, {num_nodes}): {int(edge_index.min())}..{int(edge_index.max())}")
    if edge_type.numel() and int(edge_type.min()) < 0:
        raise ValueError(f"negative edge type {int(edge_type.min())}")

    def grouped(key: Tensor, other: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        order = torch.sort(key, stable=True).indices
        ptr = torch.zeros(num_nodes + 1, dtype=torch.int64, device=key.device)
        torch.cumsum(torch.bincount(key, minlength=num_nodes), 0, out=ptr[1:])
        return ptr, other.index_select(0, order).contiguous(), edge_type.index_select(0, order).contiguous(), order

    *by_dst, dst_order = grouped(dst, src)
    *by_src, src_order = grouped(src, dst)
    position = torch.empty_like(dst_order)
    position[dst_order] = torch.arange(len(dst_order), device=dst_order.device)
    return EdgeGroups(num_nodes, *by_dst, *by_src, position.index_select(0, src_order))


def _cpu_signature() -> str:
    """What -march=native compiles for: the CPU's model and feature flags."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    lines = [line for line in info.splitlines() if line.startswith(("model name", "flags"))]
    return "\n".join(sorted(set(lines)))


def kernel_dir() -> Path:
    """The folder of built kernels, absolute: ``$TOFG_KERNEL_DIR`` unless it is unset or empty, else
    ``$XDG_CACHE_HOME/tofg/kernels``, else ``~/.cache/tofg/kernels``."""
    chosen = os.environ.get("TOFG_KERNEL_DIR")
    if chosen:
        return Path(chosen).expanduser().absolute()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base.absolute() / "tofg" / "kernels"


def _compiler() -> str:
    return os.environ.get("CC") or "cc"


def kernel_key(compiler: str) -> str | None:
    """The key of a build of this source with ``compiler`` for this CPU (None if ``compiler
    --version`` fails)."""
    try:
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return hashlib.sha256("\0".join([SOURCE.read_text(), *FLAGS, version, _cpu_signature()]).encode()).hexdigest()[:16]


def sidecar_path(folder: Path, key: str) -> Path:
    """The sidecar that names (and holds the sha256 of) the library built for ``key``."""
    return folder / f"edge_kernel-{key}.json"


class _Untrusted(Exception):
    """A kernel file that must not be loaded, and why."""


class _NotBuilt(Exception):
    """No build of this key is recorded in the folder yet."""


def _not_ours(st: os.stat_result) -> str | None:
    # what a file or folder must be for its content to be ours alone: owned by us, writable by no one else
    if st.st_uid != os.getuid():
        return f"owned by uid {st.st_uid}, not this user ({os.getuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"writable by others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def _private_folder(folder: Path) -> str | None:
    """Why ``folder`` is not a private kernel folder (None if it is); creates it (0700) if missing."""
    if DOWNLOADS_DIR in folder.parts:
        return f"{folder} is inside a shard cache's downloads ({DOWNLOADS_DIR}/); set TOFG_KERNEL_DIR elsewhere"
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = os.lstat(folder)
    except OSError as exc:
        return f"could not make the kernel folder {folder}: {exc}"
    if not stat.S_ISDIR(st.st_mode):
        return f"the kernel folder {folder} is not a folder (a link or a file)"
    reason = _not_ours(st)
    return None if reason is None else f"the kernel folder {folder} is {reason}; nothing in it is loaded"


def _load_verified(folder: Path, key: str) -> ctypes.CDLL:
    """The library the sidecar of ``key`` names, loaded after its checks (``_Untrusted`` if any fails)."""
    sidecar = sidecar_path(folder, key)
    try:
        with open(sidecar, "rb", opener=lambda p, flags: os.open(p, flags | os.O_NOFOLLOW)) as f:
            reason = _not_ours(os.fstat(f.fileno()))
            if reason is not None:
                raise _Untrusted(f"{sidecar} is {reason}")
            record = json.loads(f.read(4096))
        name, size, digest = record["file"], record["bytes"], record["sha256"]
    except FileNotFoundError:
        raise _NotBuilt from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise _Untrusted(f"{sidecar}: not a build record ({exc})") from None
    if not isinstance(name, str) or not re.fullmatch(rf"edge_kernel-{key}-[0-9a-f]{{16}}\.so", name):
        raise _Untrusted(f"{sidecar} names {name!r}, not a library of this key")
    path = folder / name
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as exc:
        raise _Untrusted(f"{path}: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        reason = "not a regular file" if not stat.S_ISREG(st.st_mode) else _not_ours(st)
        if reason is None and st.st_size != size:
            reason = f"{st.st_size} bytes, the build recorded {size}"
        if reason is None:
            with open(fd, "rb", closefd=False) as f:
                actual = hashlib.file_digest(f, "sha256").hexdigest()
            if actual != digest:
                reason = f"sha256 {actual}, the build recorded {digest}"
        if reason is not None:
            raise _Untrusted(f"{path} is {reason}")
        # the very file checked, by its descriptor: a rename or rewrite after the check changes nothing
        by_fd = f"/proc/self/fd/{fd}"
        return ctypes.CDLL(by_fd if os.path.exists(by_fd) else str(path))
    finally:
        os.close(fd)


def _build(folder: Path, key: str, compiler: str) -> str | None:
    """Build the library into a fresh name in ``folder`` and record it (why not, as a str)."""
    target = folder / f"edge_kernel-{key}-{secrets.token_hex(8)}.so"
    try:
        # built beside the target and renamed: a concurrent first use never loads half a file
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            built = Path(tmp) / target.name
            run = subprocess.run([compiler, *FLAGS, "-o", str(built), str(SOURCE), "-lm"],
                                 capture_output=True, text=True, timeout=300)
            if run.returncode:
                return f"{compiler} failed on {SOURCE.name}: {run.stderr.strip()[-2000:]}"
            os.chmod(built, 0o700)
            with open(built, "rb") as f:
                digest = hashlib.file_digest(f, "sha256").hexdigest()
            size = built.stat().st_size
            os.replace(built, target)
        # after the library is in place, so a sidecar never names a missing or half-written file
        write_text_atomic(sidecar_path(folder, key),
                          json_text({"file": target.name, "bytes": size, "sha256": digest}) + "\n")
    except (OSError, subprocess.SubprocessError) as exc:
        return f"could not build {target}: {exc}"
    return None


@cache
def _library() -> ctypes.CDLL | str:
    """The loaded kernel, or why it could not be built or trusted (a str)."""
    compiler = _compiler()
    if shutil.which(compiler) is None:
        return f"no C compiler ({compiler!r} not found; set CC)"
    key = kernel_key(compiler)
    if key is None:
        return f"{compiler} --version failed"
    folder = kernel_dir()
    reason = _private_folder(folder)
    if reason is not None:
        return reason
    try:
        return _load_verified(folder, key)
    except _NotBuilt:
        pass
    except _Untrusted as untrusted:
        warnings.warn(f"fused edge kernel: {untrusted}; not loaded, building it again", stacklevel=2)
    except OSError as exc:  # checked, yet the loader refuses it (another architecture, a noexec mount)
        return f"could not load the kernel built in {folder}: {exc}"
    failed = _build(folder, key, compiler)
    if failed is not None:
        return failed
    try:
        return _load_verified(folder, key)
    except (_NotBuilt, _Untrusted, OSError) as exc:
        return f"the kernel just built in {folder} does not load: {exc or 'its record is gone'}"


def available() -> bool:
    """Whether the fused kernel is built and loaded (building it on first call)."""
    return not isinstance(_library(), str)


def unavailable_reason() -> str | None:
    lib = _library()
    return lib if isinstance(lib, str) else None


def _function(name: str, dtype: torch.dtype):
    lib = _library()
    if isinstance(lib, str):
        raise RuntimeError(f"the fused edge kernel is unavailable: {lib}")
    return getattr(lib, f"{name}_{DTYPES[dtype]}")


@cache
def _pool(threads: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=threads, thread_name_prefix="tofg-edge-kernel")


def _ranges(ptr: Tensor, parts: int) -> list[tuple[int, int]]:
    """Split rows [0, len(ptr) - 1) into up to ``parts`` contiguous ranges of about equal edges."""
    rows, edges = len(ptr) - 1, int(ptr[-1])
    if parts <= 1 or edges < PARALLEL_MIN_EDGES:
        return [(0, rows)]
    cuts = np.searchsorted(ptr.numpy(), np.linspace(0, edges, parts + 1)[1:-1])
    bounds = [0, *sorted(set(int(c) for c in cuts) - {0, rows}), rows]
    return list(zip(bounds[:-1], bounds[1:]))


def _run(calls: list) -> None:
    """Run the zero-argument callables, on the pool when there is more than one."""
    if len(calls) == 1:
        calls[0]()
        return
    for future in [_pool(torch.get_num_threads()).submit(call) for call in calls]:
        future.result()


def _args(*values: int | float | Tensor | None) -> list:
    """ctypes arguments: tensors by address, ints as int64, floats as double."""
    out = []
    for v in values:
        if isinstance(v, Tensor):
            out.append(ctypes.c_void_p(v.data_ptr()))
        elif isinstance(v, float):
            out.append(ctypes.c_double(v))
        elif v is None:
            out.append(ctypes.c_void_p(None))
        else:
            out.append(ctypes.c_int64(v))
    return out


def _halves(ac: Tensor) -> tuple[ctypes.c_void_p, ctypes.c_void_p]:
    """The addresses of a's and c's first rows in [a | c]; both halves' rows are 2 D apart."""
    return ctypes.c_void_p(ac.data_ptr()), ctypes.c_void_p(ac.data_ptr() + ac.shape[1] // 2 * ac.element_size())


def _table(ac: Tensor, table: Tensor | None, groups: EdgeGroups) -> tuple[Tensor, int]:
    """The type table and its row stride; without types one row of zeros that every edge reads."""
    if table is None:
        return ac.new_zeros((1, ac.shape[1] // 2)), 0
    if table.dtype != ac.dtype or not table.is_contiguous() or table.shape[1] != ac.shape[1] // 2:
        raise ValueError("fused edge kernel: the type table must be contiguous (types, D) of ac's dtype")
    if groups.num_edges and int(groups.by_dst_type.max()) >= table.shape[0]:
        raise ValueError(f"fused edge kernel: edge type {int(groups.by_dst_type.max())} but {table.shape[0]} types")
    return table, table.shape[1]


def _check(ac: Tensor, groups: EdgeGroups) -> None:
    if ac.device.type != "cpu" or ac.dtype not in DTYPES or not ac.is_contiguous() or ac.shape[1] % 2:
        raise ValueError("fused edge kernel: ac must be a contiguous (N, 2D) float32 or float64 CPU tensor")
    if ac.shape[0] != groups.num_nodes:
        raise ValueError(f"fused edge kernel: ac has {ac.shape[0]} rows, the edge groups {groups.num_nodes} nodes")


def phi_sum_forward(ac: Tensor, table: Tensor | None, groups: EdgeGroups, weight: Tensor, bias: Tensor,
                    eps: float, stats: Tensor | None = None) -> Tensor:
    """``s`` (N, D) from ``ac`` = [a | c] (N, 2D) (receiver and sender halves), the type table
    (types, D) or None, and the LayerNorm's ``weight``, ``bias`` (D,) and ``eps``. ``stats`` (E, 2),
    when given, receives each edge's LayerNorm mean and 1 / std (receiver order) for the backward."""
    _check(ac, groups)
    n, d = ac.shape[0], ac.shape[1] // 2
    table, tstride = _table(ac, table, groups)
    out = ac.new_empty((n, d))
    fn, g, (a, c) = _function("phi_sum_forward", ac.dtype), groups, _halves(ac)

    def call(lo: int, hi: int):
        scratch = ac.new_empty(4 * d)
        return lambda: fn(*_args(d, lo, hi, g.by_dst_ptr, g.by_dst_src, g.by_dst_type), a, c,
                          *_args(2 * d, table, tstride, weight, bias, float(eps), out, stats, scratch))

    _run([call(lo, hi) for lo, hi in _ranges(g.by_dst_ptr, torch.get_num_threads())])
    return out


def phi_sum_backward(ac: Tensor, table: Tensor | None, groups: EdgeGroups, weight: Tensor, bias: Tensor,
                     stats: Tensor, grad_out: Tensor) -> tuple[Tensor, Tensor | None, Tensor, Tensor]:
    """(grad of ``ac`` (N, 2D), of ``table`` or None, of ``weight``, of ``bias``) for ``grad_out``
    = dL/ds (N, D), with the ``stats`` that ``phi_sum_forward`` gave."""
    _check(ac, groups)
    grad_out = grad_out.contiguous()
    n, d = ac.shape[0], ac.shape[1] // 2
    has_types = table is not None
    table, tstride = _table(ac, table, groups)
    types, blocks = table.shape[0], -(-n // BLOCK)
    grad_ac = ac.new_empty((n, 2 * d))
    partial_w, partial_b = ac.new_empty((blocks, d)), ac.new_empty((blocks, d))
    partial_t = ac.new_empty((blocks, types, d)) if has_types else None
    receivers = _function("phi_sum_backward_receivers", ac.dtype)
    senders = _function("phi_sum_backward_senders", ac.dtype)
    g, (a, c), (grad_a, grad_c) = groups, _halves(ac), _halves(grad_ac)

    def by_receiver(blo: int, bhi: int):
        scratch = ac.new_empty(8 * d)
        return lambda: receivers(*_args(d, n, BLOCK, blo, bhi, g.by_dst_ptr, g.by_dst_src, g.by_dst_type), a, c,
                                 *_args(2 * d, table, tstride, types, weight, bias, stats, grad_out), grad_a,
                                 *_args(partial_w, partial_b, partial_t, scratch))

    def by_sender(lo: int, hi: int):
        scratch = ac.new_empty(8 * d)
        return lambda: senders(*_args(d, lo, hi, g.by_src_ptr, g.by_src_dst, g.by_src_type, g.by_src_dst_pos), a, c,
                               *_args(2 * d, table, tstride, weight, bias, stats, grad_out), grad_c,
                               *_args(scratch))

    threads = torch.get_num_threads()
    # the edge count before each block, and after the last
    block_ptr = g.by_dst_ptr[(torch.arange(blocks + 1) * BLOCK).clamp(max=n)]
    _run([by_receiver(lo, hi) for lo, hi in _ranges(block_ptr, threads)]
         + [by_sender(lo, hi) for lo, hi in _ranges(g.by_src_ptr, threads)])
    reduce = _function("sum_rows_in_order", ac.dtype)
    grad_w, grad_b = ac.new_empty(d), ac.new_empty(d)
    reduce(*_args(blocks, d, partial_w, grad_w))
    reduce(*_args(blocks, d, partial_b, grad_b))
    grad_t = None
    if partial_t is not None:
        grad_t = ac.new_empty((types, d))
        reduce(*_args(blocks, types * d, partial_t, grad_t))
    return grad_ac, grad_t, grad_w, grad_b
