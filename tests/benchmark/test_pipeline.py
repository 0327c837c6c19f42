"""The harness's two sides: the plugin alone in its process's calling thread, the rest in a worker process."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import threading
from pathlib import Path

import pytest

from benchmark.api import DiscriminativeLocalizer, LocalizerError
from benchmark.belief import PoseBelief
from benchmark.episodes import EpisodeBatch
from benchmark.harness import run


class _Watcher(DiscriminativeLocalizer):
    """Logs, at each call, whether it runs in the main thread and how many threads this process has."""

    name = "watcher"
    default_config = {"log": ""}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        with open(self.config["log"], "a") as f:
            f.write(json.dumps([threading.current_thread() is threading.main_thread(), threading.active_count()]) + "\n")
        return PoseBelief.uniform(batch.size)


def test_the_plugin_runs_in_the_calling_thread_with_no_harness_thread_beside_it(bench_data: Path,
                                                                                   tmp_path: Path) -> None:
    # A harness thread beside a numpy plugin makes it wait for the interpreter lock (docs/performance.md).
    log = tmp_path / "seen.jsonl"
    before = threading.active_count()
    run(f"{__file__}:_Watcher", bench_data, out=tmp_path, figures=1, config={"log": str(log)})
    seen = [json.loads(line) for line in log.read_text().splitlines()]
    assert seen and all(main for main, _ in seen)
    assert {n for _, n in seen} == {before}
    assert threading.active_count() == before and not mp.active_children()  # the worker is gone


class _WorkerKiller(DiscriminativeLocalizer):
    """Kills the harness's worker process during its second call."""

    name = "worker_killer"

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.calls = 0

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        self.calls += 1
        if self.calls == 2:
            for child in mp.active_children():
                os.kill(child.pid, signal.SIGKILL)
                child.join()
        return PoseBelief.uniform(batch.size)


def test_a_worker_that_dies_is_a_clear_error(bench_data: Path, tmp_path: Path) -> None:
    with pytest.raises(LocalizerError, match="worker process stopped unexpectedly"):
        run(f"{__file__}:_WorkerKiller", bench_data, out=tmp_path, figures=0, batch_size=2)
    assert not mp.active_children()
