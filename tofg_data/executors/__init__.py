"""Where per-unit work (one log, one shard) runs: a local process pool or a Ray cluster.

Both take a picklable function and picklable jobs and yield results as they finish; the work
itself decides its output bytes, so either executor gives the same files.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Protocol, TypeVar

J = TypeVar("J")
R = TypeVar("R")
EXECUTORS = ("local", "ray")


class Executor(Protocol):
    def map_unordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Iterator[R]: ...


def make_executor(name: str, workers: int, address: str | None = None) -> Executor:
    """``local`` (a process pool of ``workers``; 1 runs in this process) or ``ray``."""
    if name == "local":
        from tofg_data.executors.local import LocalExecutor

        return LocalExecutor(workers)
    if name == "ray":
        from tofg_data.executors.ray_cluster import RayExecutor

        return RayExecutor(address, workers)
    raise ValueError(f"unknown executor {name!r}; expected one of {', '.join(EXECUTORS)}")
