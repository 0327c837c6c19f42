"""``--scheduler``: a scheduler with no workers yet is said once and waited on, then used once a worker joins."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from mcloc.dask_client import connect_scheduler

pytestmark = pytest.mark.slow  # a scheduler, then one worker process


def test_a_scheduler_without_workers_is_said_and_waited_on() -> None:
    from distributed import LocalCluster

    heard: list[str] = []
    got: list[Any] = []
    with LocalCluster(n_workers=0, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        t = threading.Thread(target=lambda: got.append(connect_scheduler(cluster.scheduler_address, RuntimeError,
                                                                         "mcloc-x", heard.append)), daemon=True)
        t.start()
        deadline = time.monotonic() + 30
        while not heard and time.monotonic() < deadline:
            time.sleep(0.05)
        assert heard == [f"mcloc-x: the Dask scheduler at {cluster.scheduler_address} has no workers yet; "
                         "waiting for one to join (Ctrl-C stops)"]
        assert t.is_alive() and not got  # still waiting: nothing would run
        cluster.scale(1)
        t.join(60)
        assert got, "no client once a worker joined"
        client = got[0]
        try:
            assert client.submit(sum, [1, 2]).result(timeout=30) == 3
        finally:
            client.close()
        assert len(heard) == 1
