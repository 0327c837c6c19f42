"""What the plugin's own calls go through inside a benchmark run, against the same calls in a plain loop:
page faults and involuntary context switches of the plugin's process while it is inside its calls.

    .venv/bin/python perf/plugin_side.py --data data/bench1000 --model context_prior

Runs the full protocol ``--runs`` times in this process (the counts of a process's first run differ from
its later ones), then the same discriminative plugin over the same batches in a plain loop, twice.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
from typing import Any

import benchmark.calls as calls
from benchmark.episodes import EpisodeSource
from benchmark.harness import BenchConfig, make_localizer, run
from benchmark.pipeline import batch_plan


def _usage() -> tuple[int, int]:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_minflt, r.ru_nivcsw


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="context_prior")
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    seen = [0, 0]
    inner = calls.Caller.output

    def counted(self: Any, *args: Any, **kw: Any) -> Any:
        f0, c0 = _usage()
        out = inner(self, *args, **kw)
        f1, c1 = _usage()
        seen[0] += f1 - f0
        seen[1] += c1 - c0
        return out

    calls.Caller.output = counted  # type: ignore[method-assign]
    print("| where | page faults | involuntary context switches |")
    print("|---|---|---|")
    for i in range(a.runs):
        seen[:] = [0, 0]
        with tempfile.TemporaryDirectory() as d:
            run(BenchConfig(a.model, a.data, out=d, figures=0))
        print(f"| run {i + 1}, inside the plugin's calls | {seen[0]} | {seen[1]} |", flush=True)
    calls.Caller.output = inner  # type: ignore[method-assign]
    src, loc = EpisodeSource(a.data), make_localizer(a.model)
    for i in range(2):
        faults = switches = 0
        for part in batch_plan(src.specs(), 16):
            batch = src.batch(part)
            f0, c0 = _usage()
            loc.localize(batch)  # type: ignore[attr-defined]
            f1, c1 = _usage()
            faults, switches = faults + f1 - f0, switches + c1 - c0
        print(f"| plain loop {i + 1} | {faults} | {switches} |", flush=True)


if __name__ == "__main__":
    main()
