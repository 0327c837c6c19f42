"""What the used-by `mcloc-bench --model M` costs on this machine, measured on its first episodes.

    .venv/bin/python perf/usedby_time.py --model gen_att --data data/d6000 --episodes 2 --search refined,refined:4,coarse

For each search mode (``mode:B`` adds ``--batch-size B``), runs ``mcloc-bench run --model M --data D --episodes N
--search S`` as a user types it (the bundled weights, default workers, an empty output folder), then reads its
results.json: the wall time, the candidates scored, and the time per episode; the estimate for the whole test
split (1000 scenes at each of k = 5, 10, 20) is that time per episode times 3000. The first episodes are not a
sample of the split, and the search's cost depends on each episode's likelihood surface, so the estimate is a
rough one: quote it with the episodes it came from. ``--config JSON`` is passed to every run (to time a
setting against the default, run the script once with it and once without). Writes ``--out`` (JSON) with the
CPU's name.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcloc.precision import cpu_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--search", default="refined")
    ap.add_argument("--config", default=None, help="JSON merged over the model's defaults, for every run")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    bench = Path(sys.executable).with_name("mcloc-bench")
    rows = []
    for variant in a.search.split(","):
        mode, _, bs = variant.partition(":")
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            subprocess.run([str(bench), "run", "--model", a.model, "--data", str(a.data), "--episodes",
                            str(a.episodes), "--search", mode, "--out", tmp, "--quiet",
                            *(["--batch-size", bs] if bs else []), *(["--config", a.config] if a.config else [])],
                           check=True)
            wall = time.perf_counter() - t0
            res = json.loads(next(Path(tmp).rglob("results.json")).read_text())
        t = res["timing"]
        n = t["episodes_scored_now"]
        row = {"search": mode, "config": a.config, "batch_size": int(bs) if bs else None, "episodes": n,
               "command_s": wall, "run_s": t["total_s"],
               "s_per_episode": t["total_s"] / n, "candidates_per_episode": t["candidates"] / n,
               "candidates_per_s": t["candidates_per_s"], "plugin_processes": t["plugin_processes"],
               "estimate_3000_h": t["total_s"] / n * 3000 / 3600}
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {"model": a.model, "data": str(a.data), "cpu": cpu_model(), "rows": rows}
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
