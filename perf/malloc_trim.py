"""What glibc's heap trimming costs numpy work of the benchmark's sizes, and what ``mcloc.memory`` saves.

    .venv/bin/python perf/malloc_trim.py --data data/bench1000

Each row runs in a fresh process, once with glibc's default (dynamic) thresholds and once after
``mcloc.memory.keep_freed_memory()``, alternated ``--repeat`` times; the minimum time per call and the
minor page faults per call are printed:
- ``temporaries``: ``np.exp(a - m).sum(axis=1)`` on a 16 x 10000 float64 map (1.28 MB), two temporaries
  of its size per call: the shape of a belief check or a normalization written the plain numpy way;
- ``nearest_view``: ``NearestView.log_likelihood`` on a k = 20 batch of 16 episodes, 2048 candidates each
  (its temporaries about 15 MB), the call the full generative search makes 5 times per batch;
- ``train_disc`` / ``train_gen``: one ``mcloc-train`` step (bf16, Adam) of the ``small`` preset on a random
  batch of 36, one thread.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from typing import Any


def _train_step(model: str) -> Any:
    import torch
    from gqn_speed import train_step

    torch.set_num_threads(1)
    net, step_of = train_step(model, "small")
    step = step_of(net)
    step()
    return step


def _child(what: str, keep: bool, data: str, n: int) -> dict[str, float]:
    import resource

    import numpy as np

    from mcloc.memory import keep_freed_memory

    if keep:
        keep_freed_memory()
    if what == "temporaries":
        a = np.full((16, 10000), -np.log(10000.0))
        m = a.max(axis=1, keepdims=True)

        def call() -> None:
            np.exp(a - m).sum(axis=1)
    elif what.startswith("train_"):
        call = _train_step(what[len("train_"):])
    else:
        from benchmark.episodes import EpisodeSource
        from benchmark.harness import make_localizer
        from benchmark.pipeline import batch_plan

        src = EpisodeSource(data)
        part = [p for p in batch_plan(src.specs(), 16) if p[0].k == 20][0]
        batch, loc = src.batch(part), make_localizer("nearest_view")
        state = loc.encode(batch)  # type: ignore[attr-defined]
        cand = np.repeat(src.poses(part)[:, -1:], 2048, axis=1)
        cand[:, :, 0] = np.linspace(-1, 1, 2048)

        def call() -> None:
            loc.log_likelihood(state, batch, cand)  # type: ignore[attr-defined]
    call()
    best, f0 = float("inf"), resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(n):
        t = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - t)
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / n
    return {"ms": 1e3 * best, "faults": faults}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        what, keep, n = a.child
        print(json.dumps(_child(what, keep == "1", a.data, int(n))))
        return
    print("| call | glibc default ms | faults/call | keep_freed_memory ms | faults/call | ratio |")
    print("|---|---|---|---|---|---|")
    for what, n in (("temporaries", 200), ("nearest_view", 20), ("train_disc", 8), ("train_gen", 8)):
        res: dict[str, list[dict[str, float]]] = {"0": [], "1": []}
        for i in range(a.repeat):
            for keep in ("01" if i % 2 == 0 else "10"):
                out = subprocess.run([sys.executable, __file__, "--data", a.data, "--child", what, keep, str(n)],
                                     capture_output=True, text=True, check=True).stdout
                res[keep].append(json.loads(out))
        d, k = (min(res[x], key=lambda r: r["ms"]) for x in "01")
        print(f"| {what} | {d['ms']:.3f} | {d['faults']:.0f} | {k['ms']:.3f} | {k['faults']:.0f} | "
              f"{d['ms'] / k['ms']:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
