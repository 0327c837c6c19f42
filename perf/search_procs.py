"""A generative run's search processes: one x, y process with two threads against two with one thread each
(each beside the yaw process), alternated, on the same episodes.

    .venv/bin/python perf/search_procs.py --model gen_att --data data/t100 --episodes 4 --repeats 2

Prints each configuration's wall time for the run (plugin hosts started, models loaded and, with the
default ``compile``, compiled included) and episodes per second; the CPU model comes first.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path


def main() -> None:
    from benchmark.harness import BenchConfig, run
    from benchmark.search import SearchPlan
    from mcloc.precision import cpu_model

    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="gen_att")
    ap.add_argument("--data", type=Path, default=Path("data"))
    ap.add_argument("--episodes", type=int, default=4, help="test scenes per k")
    ap.add_argument("--contexts", default="20")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--config", default=None)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    contexts = tuple(int(k) for k in a.contexts.split(","))
    configs = {"1 process x 2 threads": (1, 2), "2 processes x 1 thread": (2, 1)}
    rows: dict[str, list[float]] = {k: [] for k in configs}
    print(f"CPU: {cpu_model()}")
    for rep in range(a.repeats):
        for name, (workers, threads) in configs.items():
            out = Path(tempfile.mkdtemp())
            t0 = time.perf_counter()
            run(BenchConfig(a.model, a.data, out=out, contexts=contexts, episodes=a.episodes, figures=0,
                            workers=workers, config=json.loads(a.config) if a.config else None,
                            search=SearchPlan(threads=threads)))
            dt = time.perf_counter() - t0
            shutil.rmtree(out)
            rows[name].append(dt)
            n = a.episodes * len(contexts)
            print(f"repeat {rep}: {name}: {dt:.1f} s, {n / dt:.3f} episodes/s", flush=True)
    summary = {k: {"seconds": v, "best_s": min(v)} for k, v in rows.items()}
    print(json.dumps(summary, indent=1))
    if a.out:
        a.out.write_text(json.dumps({"cpu": cpu_model(), "model": a.model, "episodes": a.episodes,
                                     "contexts": list(contexts), **summary}, indent=1))


if __name__ == "__main__":
    main()
