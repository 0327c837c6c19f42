"""What the generator's matching reader (``gen_match``, docs/models.md section 6) costs the search: the ``gen_att``
plugin's ``log_likelihood`` at ``small`` and at ``small_match``, seeded initial weights (speed does not depend on
training), alternated in one process, one thread, the plugin's own precision (``auto``).

    .venv/bin/python perf/gen_match_cost.py --candidates 512 --repeats 3 --out perf/results/gen_match_cost.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from gqn_speed import candidate_poses  # perf/ is on the path when this script runs

from baselines.learned import GenAtt
from benchmark.checker import synthetic_batch
from mcloc.precision import cpu_model


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--candidates", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    batch, _ = synthetic_batch(2, 20)
    n = a.candidates
    cands = candidate_poses(n)
    plugins = {p: GenAtt(config={"preset": p}) for p in ("small", "small_match")}
    enc = {p: m.encode(batch) for p, m in plugins.items()}
    times: dict[str, list[float]] = {p: [] for p in plugins}
    for p, m in plugins.items():  # one untimed call each
        m.log_likelihood(enc[p], batch, cands[:, :16])
    for _ in range(a.repeats):
        for p, m in plugins.items():
            t0 = time.perf_counter()
            m.log_likelihood(enc[p], batch, cands)
            times[p].append(time.perf_counter() - t0)
    rec = {p: {"candidates_per_s": 2 * n / min(ts), "seconds": ts, "precision": plugins[p].config["precision"]}
           for p, ts in times.items()}
    rec["ratio_small_over_small_match"] = rec["small"]["candidates_per_s"] / rec["small_match"]["candidates_per_s"]
    rec["cpu"] = cpu_model()
    rec["torch"] = torch.__version__
    print(json.dumps(rec, indent=1))
    if a.out:
        a.out.write_text(json.dumps(rec, indent=1) + "\n")


if __name__ == "__main__":
    main()
