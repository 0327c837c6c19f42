"""Benchmark harness speed: what the harness adds to a run of each built-in, its time per episode, and the
candidate poses per second that the generative grid search feeds a plugin.

    .venv/bin/python perf/bench.py --data data/bench1000

For each model, two timings of the same work, alternated ``--repeat`` times (the minimum of each is kept,
and each adjacent pair's ratio is listed too: the machine's speed drifts, so the spread shows the noise):

- ``run``: the wall time of a whole ``benchmark.harness.run(...)`` call, full protocol (k = 5, 10, 20 over the
  test split), no figures: opening the data, drawing the episodes, loading, calling the plugin, building the
  maps, validating, scoring, aggregating with bootstrap CIs and writing every results file.
- ``bare``: the time inside the plugin's calls on the same batches in a plain loop, each batch loaded just
  before its call (not timed): ``localize`` for a discriminative plugin; for a generative one, ``encode``
  (once per search) and ``log_likelihood`` on exactly the candidates the search fed it (recorded
  beforehand, each copied just before its call), so neither loading, candidate building nor map assembly
  is counted.

"harness adds" is (run - bare) / bare: how much longer a benchmark run takes than the model's own work.
The run's own split (time inside the plugin's calls, measured in the run) is shown too.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.api import GenerativeLocalizer
from benchmark.episodes import EpisodeSource
from benchmark.harness import BenchConfig, make_localizer, run
from benchmark.pipeline import batch_plan
from benchmark.search import conditioning_of, search_scores

RUNS = [("uniform", "full"), ("context_prior", "full"), ("nearest_image", "full"), ("nearest_view", "full"),
        ("nearest_view", "coarse")]


class _Recorder(GenerativeLocalizer):
    """Wraps a generative plugin and keeps what the search feeds it: None for an ``encode`` call (one per
    search), else the candidate array of a ``log_likelihood`` call."""

    name = "recorder"

    def __init__(self, inner: GenerativeLocalizer):
        super().__init__()
        self.inner, self.calls = inner, []  # type: list[np.ndarray | None]

    def encode(self, batch: Any) -> Any:
        self.calls.append(None)
        return self.inner.encode(batch)

    def log_likelihood(self, state: Any, batch: Any, poses: np.ndarray) -> np.ndarray:
        self.calls.append(np.array(poses))
        return self.inner.log_likelihood(state, batch, poses)


def _parts(data: str, batch_size: int, episodes: int | None) -> tuple[EpisodeSource, list[list[Any]]]:
    """The split and the episodes in batches, as the harness plans them (:func:`benchmark.pipeline.batch_plan`)."""
    src = EpisodeSource(data)
    return src, batch_plan(src.specs(episodes=episodes), batch_size)


def _replay(model: str, search: str, src: EpisodeSource, parts: list[list[Any]]) -> list[list[Any]] | None:
    """What the search feeds a generative plugin, per batch (None for a discriminative one)."""
    loc = make_localizer(model)
    if not isinstance(loc, GenerativeLocalizer):
        return None
    rec, calls = _Recorder(loc), []
    for part in parts:
        rec.calls = []
        search_scores(rec, src.batch(part), conditioning_of(src.poses(part)[:, -1]), search)
        calls.append(rec.calls)
    return calls


def _bare(model: str, src: EpisodeSource, parts: list[list[Any]], calls: list[list[Any]] | None) -> float:
    """Seconds inside the plugin's calls, each batch loaded (and each candidate array copied) just before, as
    in a user's own loop: the data is as fresh in the caches as the harness makes it."""
    loc = make_localizer(model)
    total = 0.0
    for n, part in enumerate(parts):
        batch = src.batch(part)
        if calls is None:
            t = time.perf_counter()
            loc.localize(batch)  # type: ignore[attr-defined]
            total += time.perf_counter() - t
            continue
        state = None
        for c in calls[n]:
            c = None if c is None else c.copy()
            t = time.perf_counter()
            if c is None:
                state = loc.encode(batch)  # type: ignore[attr-defined]
            else:
                loc.log_likelihood(state, batch, c)  # type: ignore[attr-defined]
            total += time.perf_counter() - t
    return total


def _run(model: str, search: str, data: str, episodes: int | None) -> tuple[float, dict[str, Any]]:
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        path = run(BenchConfig(model, data, out=d, episodes=episodes, figures=0, search=search))
        wall = time.perf_counter() - t
        return wall, json.loads(Path(path).read_text())["timing"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", default=None, help="comma-separated rows, e.g. nearest_view:coarse,context_prior")
    a = ap.parse_args()
    rows = RUNS if a.only is None else [(r.split(":")[0], (r.split(":") + ["full"])[1]) for r in a.only.split(",")]
    src, parts = _parts(a.data, 16, a.episodes)
    n = sum(len(p) for p in parts)
    _run("uniform", "full", a.data, a.episodes)  # warm: imports, the split cache, the page cache
    print("| model | search | episodes | run s | bare s | harness adds | model ms/episode | harness ms/episode | "
          "in-run model s | candidates/s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for model, search in rows:
        runs, bares = [], []
        calls = _replay(model, search, src, parts)
        for i in range(a.repeat):  # alternate the order so that drift of the machine's speed cancels
            if i % 2:
                bares.append(_bare(model, src, parts, calls))
                runs.append(_run(model, search, a.data, a.episodes))
            else:
                runs.append(_run(model, search, a.data, a.episodes))
                bares.append(_bare(model, src, parts, calls))
        wall, timing = min(runs, key=lambda r: r[0])
        bare = min(bares)
        ratios = sorted((r[0] - b) / b for r, b in zip(runs, bares, strict=True) if b > 0)
        cps = f"{timing['candidates_per_s']:,.0f}" if timing.get("candidates_per_s") else "-"
        srch = search if model == "nearest_view" else "-"
        adds = (f"{(wall - bare) / bare:.1%} (pairs: {', '.join(f'{r:.1%}' for r in ratios)})"
                if bare > 0.05 * wall else "(model does almost nothing)")
        del calls
        print(f"| {model} | {srch} | {n} | {wall:.2f} | {bare:.2f} | {adds} | {1e3 * bare / n:.2f} | "
              f"{1e3 * (wall - bare) / n:.2f} | {timing['model_s']:.2f} | {cps} |", flush=True)

if __name__ == "__main__":
    main()
