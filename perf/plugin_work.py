"""The fixed plugin workload that the harness's noise and contention measurements time."""

from __future__ import annotations

import time
from collections.abc import Callable

from benchmark.episodes import EpisodeBatch, EpisodeSource
from benchmark.harness import make_localizer
from benchmark.pipeline import batch_plan


def context_prior_work(data: str, every: int) -> tuple[Callable[[], float], list[EpisodeBatch]]:
    """``work()``: seconds for ``context_prior`` on every ``every``-th batch of the full protocol (loaded
    once, up front), and those batches."""
    src = EpisodeSource(data)
    batches = [src.batch(p) for p in batch_plan(src.specs(), 16)[::every]]
    loc = make_localizer("context_prior")

    def work() -> float:
        t = time.perf_counter()
        for b in batches:
            loc.localize(b)  # type: ignore[attr-defined]
        return time.perf_counter() - t

    return work, batches
