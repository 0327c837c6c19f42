"""Whole runs of a generative plugin, eager against ``{"compile": true}``, alternated, each with an empty
inductor cache (so the compiled run pays its compiling, as a first run on a machine does).

    .venv/bin/python perf/compile_run.py --model gen_att --data data/t100 --episodes 8 --contexts 20

Prints the CPU, each run's wall time (search processes started, model loaded and compiled included) and
the plugin's candidates per second inside its calls.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path


def main() -> None:
    from benchmark.harness import BenchConfig, run
    from mcloc.precision import cpu_model

    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="gen_att")
    ap.add_argument("--data", type=Path, default=Path("data"))
    ap.add_argument("--episodes", type=int, default=8, help="test scenes per k")
    ap.add_argument("--contexts", default="20")
    ap.add_argument("--search", default="refined")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    contexts = tuple(int(k) for k in a.contexts.split(","))
    print(f"CPU: {cpu_model()}")
    rows: list[dict] = []
    for rep in range(a.repeats):
        for compiled in (False, True):
            out, cache = Path(tempfile.mkdtemp()), tempfile.mkdtemp()
            os.environ["TORCHINDUCTOR_CACHE_DIR"] = cache  # the search processes inherit it
            t0 = time.perf_counter()
            res = run(BenchConfig(a.model, a.data, out=out, contexts=contexts, episodes=a.episodes, figures=0,
                                  config={"compile": compiled}, search=a.search))
            dt = time.perf_counter() - t0
            timing = json.loads(res.read_text())["timing"]
            shutil.rmtree(out)
            shutil.rmtree(cache, ignore_errors=True)
            rows.append({"repeat": rep, "compile": compiled, "wall_s": dt,
                         "candidates_per_s": timing["candidates_per_s"], "candidates": timing["candidates"]})
            print(json.dumps(rows[-1]), flush=True)
    if a.out:
        a.out.write_text(json.dumps({"cpu": cpu_model(), "model": a.model, "episodes": a.episodes,
                                     "contexts": list(contexts), "search": a.search, "runs": rows}, indent=1))


if __name__ == "__main__":
    main()
