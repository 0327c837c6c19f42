"""Training step time, eager against ``mcloc-train --compile`` (torch.compile), per model and preset, in one run.

    .venv/bin/python perf/gqn_train_compile.py --presets small paper --models gen gen_att --threads 1

The step is mcloc-train's after the sigma annealing: batch 36 x (20 context + 1 target) at 32 x 32 of random
data, bf16 autocast with channels_last, forward, backward and the Adam step. Each model runs in its own
process; the eager and compiled steps alternate ``--rounds`` times and the minimum of each is kept.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path

from gqn_speed import best_time, per_model, train_step


def measure(model: str, preset: str, threads: int, rounds: int, q: mp.Queue) -> None:
    import torch

    if threads:
        torch.set_num_threads(threads)
    net, step = train_step(model, preset)
    compiled = torch.compile(net, dynamic=False)

    t0 = time.perf_counter()
    step(compiled)()
    first = time.perf_counter() - t0
    step(net)()
    eager, comp = [], []
    for _ in range(rounds):
        eager.append(best_time(step(net), 3, warm=False))
        comp.append(best_time(step(compiled), 3, warm=False))
    q.put({"model": model, "preset": preset, "threads": threads, "eager_s": min(eager), "compiled_s": min(comp),
           "speedup": min(eager) / min(comp), "first_compiled_step_s": first})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--presets", nargs="+", default=["small", "paper"])
    ap.add_argument("--models", nargs="+", default=["gen", "gen_att", "disc", "disc_att"])
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    rows = []
    for preset, model, r in per_model(measure, a.presets, a.models, a.threads, a.rounds):
        rows.append(r)
        print(f"{preset:6s} {model:9s} eager {r['eager_s']:.3f} s  compiled {r['compiled_s']:.3f} s  "
              f"{r['speedup']:.2f}x  (first compiled step {r['first_compiled_step_s']:.0f} s)", flush=True)
    if a.out:
        a.out.write_text(json.dumps({"threads": a.threads, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
