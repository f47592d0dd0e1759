"""The local pool stopped halfway (SIGTERM's ``SystemExit`` in its frame, or a caller that took the
stop and drops the results): no worker is left computing and the pool's thread is gone before this
returns, so nothing of the pool is alive when the interpreter exits."""

from __future__ import annotations

import time

import pytest

from tofg_data.executors import local
from tofg_data.executors.local import GRACE_S, LocalExecutor


@pytest.mark.parametrize("stop", ["SystemExit in the pool's frame", "caller stopping"])
def test_a_stopped_map_leaves_no_worker_and_no_pool_thread(stop, monkeypatch):
    results = LocalExecutor(2).map_unordered(time.sleep, [0, 60, 60, 60])
    assert next(results) is None  # the pool is at work: two workers asleep for a minute
    (pool,) = local._RUNNING
    thread, workers = pool._executor_manager_thread, list(pool._processes.values())
    t0 = time.monotonic()
    if stop == "caller stopping":
        monkeypatch.setitem(local._DEFERRED, "stopping", 1)  # what the SIGTERM handler sets
        results.close()
    else:
        with pytest.raises(SystemExit):
            results.throw(SystemExit(143))
    assert not thread.is_alive()
    assert not any(worker.is_alive() for worker in workers)
    assert time.monotonic() - t0 < GRACE_S  # terminated, not waited for nor killed after the grace
    assert not local._RUNNING
