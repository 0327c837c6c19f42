"""What ``mcloc-bench run --sandbox`` costs: a plugin host's start-up (built and described, then closed) with and
without the sandbox, and whole runs of a discriminative and a generative built-in, alternated, on the same
episodes.

    .venv/bin/python perf/sandbox_cost.py --data data/d6000 --episodes 20 --out perf/results/sandbox_cost.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from benchmark.harness import BenchConfig, run
from benchmark.hosts import describe_in_host
from benchmark.plugins import PluginSpec
from benchmark.sandbox import Sandbox
from mcloc.precision import cpu_model


def _host_start(model: str, box: Sandbox | None) -> float:
    t = time.perf_counter()
    describe_in_host(PluginSpec(model, {}, "cpu", None), box)
    return time.perf_counter() - t


def _run(model: str, data: str, episodes: int, box: bool, search: str) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        path = run(BenchConfig(model, data, d, contexts=(5, 10, 20), episodes=episodes, figures=0, sandbox=box,
                               search=search))
        wall = time.perf_counter() - t
        return wall, json.loads(Path(path).read_text())["timing"]["model_s"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    out: dict = {"cpu": cpu_model(), "episodes_per_k": a.episodes, "host_start_s": {}, "runs": {}}
    for model in ("context_prior", "gen_att"):
        times: dict[str, list[float]] = {"plain": [], "sandbox": []}
        for _ in range(a.repeats):
            for name, box in (("plain", None), ("sandbox", Sandbox())):
                times[name].append(_host_start(model, box))
        out["host_start_s"][model] = {k: statistics.median(v) for k, v in times.items()}
        print(model, "host start (median s):", out["host_start_s"][model])
    for model, search, eps in (("context_prior", "refined", a.episodes), ("gen_att", "coarse", max(1, a.episodes // 10))):
        rows: dict[str, list[list[float]]] = {"plain": [], "sandbox": []}
        for _ in range(a.repeats):
            for name in ("plain", "sandbox"):
                rows[name].append(list(_run(model, a.data, eps, name == "sandbox", search)))
        med = {k: {"wall_s": statistics.median(r[0] for r in v), "model_s": statistics.median(r[1] for r in v)}
               for k, v in rows.items()}
        med["wall_ratio"] = med["sandbox"]["wall_s"] / med["plain"]["wall_s"]
        out["runs"][f"{model} ({search}, {eps}/k)"] = med
        print(model, med)
    if a.out:
        a.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
