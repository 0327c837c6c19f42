"""The generative coarse search per episode, eager against ``{"compile": true}``, in one process, one thread.

    .venv/bin/python perf/gqn_coarse_compile.py --data data/d6000 --checkpoint runs/gen/last.pt

Scores the first ``--episodes`` test scenes at k = 20 in batches of 16 with the coarse search (625 + 256
x, y and 36 + 40 yaw candidates per episode); the first batch (which compiles) is timed apart from the rest.
"""

from __future__ import annotations

import argparse
import time

import torch

from benchmark.episodes import EpisodeSource
from benchmark.harness import make_localizer
from benchmark.pipeline import batch_plan
from benchmark.search import grid_search


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--model", default="gen")
    ap.add_argument("--episodes", type=int, default=80)
    a = ap.parse_args()
    torch.set_num_threads(1)
    src = EpisodeSource(a.data)
    parts = batch_plan(src.specs((20,), episodes=a.episodes), 16)
    for cfg in ({"compile": True}, {}):
        loc = make_localizer(a.model, config=cfg, checkpoint=a.checkpoint)
        t = time.perf_counter()
        grid_search(loc, src.batch(parts[0]), src.poses(parts[0])[:, -1], "coarse")  # type: ignore[arg-type]
        first = time.perf_counter() - t
        t = time.perf_counter()
        for p in parts[1:]:
            grid_search(loc, src.batch(p), src.poses(p)[:, -1], "coarse")  # type: ignore[arg-type]
        n = sum(len(p) for p in parts[1:])
        name = "compiled" if cfg else "eager"
        print(f"{a.model} {name}: first batch {first:.1f} s, then {(time.perf_counter() - t) / n:.3f} s per episode "
              f"over {n} episodes", flush=True)


if __name__ == "__main__":
    main()
