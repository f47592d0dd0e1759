"""Progress from worker processes: they put (unit, done, total, stage) on a queue that a thread
of the calling process drains into a callback (a rich progress bar, say)."""

from __future__ import annotations

import multiprocessing
import queue
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from tofg_data.executors.local import starting_processes

ProgressCallback = Callable[[str, int, int, str], None]  # (unit, steps done, steps in all, stage)


@contextmanager
def progress_queue(local: bool, workers: int, on_progress: ProgressCallback | None) -> Iterator[object | None]:
    """A queue to hand to the work (None when nobody listens, or on Ray, whose tasks report when
    they finish): a manager's queue for a process pool, a plain one in this process."""
    if on_progress is None or not local:
        yield None
        return
    manager = None
    try:
        with starting_processes():  # the manager (and the fork server, if it is the first child) start whole
            manager = multiprocessing.get_context("forkserver").Manager() if workers > 1 else None
        q = manager.Queue() if manager else queue.SimpleQueue()

        def drain() -> None:
            while (item := q.get()) is not None:
                on_progress(*item)

        thread = threading.Thread(target=drain, daemon=True)
        thread.start()
        try:
            yield q
        finally:
            q.put(None)
            thread.join()
    finally:  # also when a SIGTERM held back during the start is taken: the manager never outlives this
        if manager:
            manager.shutdown()
