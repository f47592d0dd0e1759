"""A local process pool (or this process, for one worker)."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import TypeVar

J = TypeVar("J")
R = TypeVar("R")


class LocalExecutor:
    """Workers are forked from a fork server, not from the caller: forking a process whose
    polars / Arrow thread pools are running can deadlock or kill the child."""

    def __init__(self, workers: int) -> None:
        self.workers = max(1, workers)

    def map_unordered(self, fn: Callable[[J], R], jobs: Iterable[J]) -> Iterator[R]:
        jobs = list(jobs)
        if self.workers == 1:
            yield from map(fn, jobs)
            return
        # one task per job; workers are recycled so memory stays bounded by one unit of work
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload([fn.__module__])  # each child starts with the work's imports
        pool = ProcessPoolExecutor(max_workers=self.workers, max_tasks_per_child=1, mp_context=context)
        try:
            pending = {pool.submit(fn, job) for job in jobs}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
        finally:  # a caller that stops early (fail fast) cancels what has not started
            pool.shutdown(wait=True, cancel_futures=True)
