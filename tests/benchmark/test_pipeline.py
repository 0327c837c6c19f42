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
from benchmark.episodes import EpisodeBatch, EpisodeSpec
from benchmark.harness import BenchConfig, run
from benchmark.pipeline import batch_plan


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
    run(BenchConfig(f"{__file__}:_Watcher", bench_data, out=tmp_path, figures=1, config={"log": str(log)}))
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
        run(BenchConfig(f"{__file__}:_WorkerKiller", bench_data, out=tmp_path, figures=0, batch_size=2))
    assert not mp.active_children()


def _blas_threads() -> int:
    from threadpoolctl import threadpool_info

    return max((p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"), default=0)


class _BlasWatcher(DiscriminativeLocalizer):
    """Logs, at each call, how many threads BLAS may use in the plugin's process."""

    name = "blas_watcher"
    default_config = {"log": ""}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        with open(self.config["log"], "a") as f:
            f.write(f"{_blas_threads()}\n")
        return PoseBelief.uniform(batch.size)


def _child_blas_threads(q: mp.Queue) -> None:
    from benchmark.pipeline import one_blas_thread

    one_blas_thread()
    q.put(_blas_threads())


@pytest.mark.skipif(_blas_threads() < 2, reason="BLAS runs one thread here anyway")
def test_the_worker_keeps_blas_to_one_thread_and_the_plugin_keeps_its_own(bench_data: Path,
                                                                           tmp_path: Path) -> None:
    # The worker's bootstrap product would wake spinning BLAS threads beside the plugin (docs/performance.md).
    before, log = _blas_threads(), tmp_path / "blas.txt"
    run(BenchConfig(f"{__file__}:_BlasWatcher", bench_data, out=tmp_path, figures=0, config={"log": str(log)}))
    assert {int(n) for n in log.read_text().split()} == {before}
    assert _blas_threads() == before
    q = mp.get_context("fork").Queue()
    p = mp.get_context("fork").Process(target=_child_blas_threads, args=(q,))
    p.start()
    assert q.get(timeout=30) == 1
    p.join()
    assert _blas_threads() == before


@pytest.mark.parametrize("counts,batch", [((1000, 1000, 1000), 1), ((3, 40, 17), 1), ((37, 5, 100), 16)])
def test_the_batch_plan_spreads_every_context_size_over_the_run(counts: tuple[int, ...], batch: int) -> None:
    """So that the progress bar's rate is the whole run's from the start, and a stopped run has the first scenes
    of every k: after any number m of the N batches, each k has had within 2 of its share m * n_k / N (the
    interleaving puts a k's i-th batch at (i + 1/2) / n_k: at most 1/2 + 3/2 * n_k / N off with 3 sizes)."""
    specs = [EpisodeSpec(k, s, (0,), 1) for k, n in zip((5, 10, 20), counts, strict=True) for s in range(n)]
    plan = batch_plan(specs, batch)
    for k in (5, 10, 20):  # each k's batches hold its episodes once each, in order, one k per batch
        assert [s for p in plan if p[0].k == k for s in p] == [s for s in specs if s.k == k]
    assert all(len({s.k for s in p}) == 1 and len(p) <= batch for p in plan)
    n = {k: sum(p[0].k == k for p in plan) for k in (5, 10, 20)}
    seen = dict.fromkeys(n, 0)
    for m, p in enumerate(plan, 1):
        seen[p[0].k] += 1
        assert all(abs(seen[k] - m * n[k] / len(plan)) < 2 for k in n), (m, seen)
    assert batch_plan(specs, batch) == plan  # a pure function of the episodes
