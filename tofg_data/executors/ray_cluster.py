"""Ray: one task per unit of work on a cluster (or a local Ray instance when no address)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

J = TypeVar("J")
R = TypeVar("R")


class RayExecutor:
    def __init__(self, address: str | None, workers: int) -> None:
        try:
            import ray
        except ImportError:
            raise RuntimeError("--executor ray needs Ray: pip install 'ray>=2.40'") from None
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            # no address: a local instance with `workers` CPUs; "auto" joins a running cluster
            kwargs = {"address": address} if address else {"num_cpus": max(1, workers)}
            ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
            self._started = True

    def map_unordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Iterator[R]:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        pending = [remote.remote(job) for job in jobs]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        finally:
            if self._started:
                ray.shutdown()
