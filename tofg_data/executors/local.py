"""A local process pool (or this process, for one worker), whose workers a main process told to stop
(SIGTERM: ``exit_on_sigterm``) stops with it instead of leaving them computing."""

from __future__ import annotations

import multiprocessing
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from types import FrameType
from typing import TypeVar

J = TypeVar("J")
R = TypeVar("R")
# how long a worker told to stop (SIGTERM) may take before it is killed
GRACE_S = 5.0

# the pools running in this process, whose workers terminate_workers stops
_RUNNING: set[ProcessPoolExecutor] = set()
# a SIGTERM that came while this process was starting children (``starting_processes``), taken at its end;
# "stopping" once one was taken
_DEFERRED: dict[str, int] = {"depth": 0, "signal": 0, "stopping": 0}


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
        _RUNNING.add(pool)
        told_to_stop = False
        try:
            with starting_processes():  # the first submits start the workers (later ones: the pool's thread)
                pending = {pool.submit(fn, job) for job in jobs}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
        except (SystemExit, KeyboardInterrupt):
            told_to_stop = True
            raise
        finally:  # a caller that stops early (fail fast) cancels what has not started
            _RUNNING.discard(pool)
            if told_to_stop or _DEFERRED["stopping"]:  # also when the stop reached the caller, not this frame
                # the work in progress goes too. The pool's thread, finding a worker gone, fails what is
                # left and terminates the rest, a replacement it started after the signal's terminate among
                # them. (No shutdown(wait=False) first: it forgets the workers and the thread, and a thread
                # still running at exit races the interpreter's pool cleanup into a traceback on 3.11.)
                _terminate(pool)
            pool.shutdown(wait=True, cancel_futures=True)  # waits for the thread, which waits for the workers


def terminate_workers() -> None:
    """Stop the workers of every pool running in this process (``_terminate``)."""
    for pool in list(_RUNNING):
        _terminate(pool)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """SIGTERM to every worker of ``pool``, and SIGKILL to those still there after ``GRACE_S``;
    each is waited for, so none is left behind."""
    # ProcessPoolExecutor has no public way to stop workers that are running a task (before 3.14)
    processes = list((pool._processes or {}).values())
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(GRACE_S)
        if process.is_alive():
            process.kill()
            process.join()


@contextmanager
def starting_processes() -> Iterator[None]:
    """Hold back a SIGTERM (of ``exit_on_sigterm``) while this block starts child processes, and
    take it at the block's end: a child whose start is cut off halfway (the fork server and a
    manager hand each other addresses) dies with a traceback instead of stopping quietly. Only the
    main thread, which takes the signals, holds them back."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _DEFERRED["depth"] += 1
    try:
        yield
    finally:
        _DEFERRED["depth"] -= 1
    if not _DEFERRED["depth"] and _DEFERRED["signal"]:
        _stop(_DEFERRED["signal"], None)


def _stop(signum: int, frame: FrameType | None) -> None:
    if _DEFERRED["depth"]:
        _DEFERRED["signal"] = signum
        return
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _DEFERRED["stopping"] = 1
    terminate_workers()
    raise SystemExit(128 + signum)


def exit_on_sigterm() -> None:
    """Make SIGTERM (what a batch scheduler sends the main process) stop this process's pool
    workers and exit with 143 (128 + 15) through ``SystemExit``, so that every ``finally`` runs:
    temporary files go, a progress manager shuts down, a child command is stopped in turn. A
    second SIGTERM during that cleanup is ignored. Only the main thread can take signals; elsewhere
    this does nothing."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _stop)
