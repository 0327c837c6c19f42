"""How the generative plugins' ``rows`` (candidates per forward pass) sets their scoring speed, on real episodes.

    .venv/bin/python perf/gqn_rows.py --data data/d6000 --models gen gen_att --rows 64 128 256 1024 \
        --out perf/results/gqn_rows_epyc.json

For each bundled model and each k in ``--contexts``, one test episode's target is scored at ``--candidates``
random x, y poses (its true z, yaw and pitch, as the x, y search asks) with each ``rows`` setting in turn,
alternated over ``--repeat`` rounds after a warm-up, in one process with ``--threads`` threads (1: what each of
the benchmark's search processes runs with). Prints and writes candidates per second per setting (the best and
all rounds) and the largest |difference| of each setting's scores from the first setting's, with the CPU's
name and the resolved precision. Run it alone on the machine: compare settings within one run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--models", nargs="+", default=["gen", "gen_att"])
    ap.add_argument("--rows", type=int, nargs="+", default=[64, 128, 256, 1024])
    ap.add_argument("--contexts", type=int, nargs="+", default=[5, 20])
    ap.add_argument("--candidates", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--precision", default="auto")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    import torch

    from benchmark.episodes import EpisodeSource
    from benchmark.grids import X, Y
    from benchmark.harness import make_localizer
    from mcloc.precision import cpu_model

    torch.set_num_threads(a.threads)
    src = EpisodeSource(a.data)
    rng = np.random.default_rng(0)
    out: dict = {"cpu": cpu_model(), "threads": a.threads, "candidates": a.candidates, "runs": []}
    print(f"{out['cpu']}, {a.threads} thread(s), {a.candidates} candidates per call")
    for model in a.models:
        locs = {r: make_localizer(model, {"rows": r, "precision": a.precision}, "cpu", None) for r in a.rows}
        out["precision"] = next(iter(locs.values())).config["precision"]
        for k in a.contexts:
            spec = next(s for s in src.specs((k,), 0, 1))
            batch, truth = src.batch([spec]), src.poses([spec])[:, -1]
            poses = np.repeat(truth[:, None, :], a.candidates, 1)
            poses[0, :, 0] = rng.uniform(X.lo, X.hi, a.candidates)
            poses[0, :, 1] = rng.uniform(Y.lo, Y.hi, a.candidates)
            states = {r: loc.encode(batch) for r, loc in locs.items()}
            ref = None
            diff = {}
            for r, loc in locs.items():  # warm-up, and the scores compared
                s = loc.log_likelihood(states[r], batch, poses)
                ref = s if ref is None else ref
                diff[r] = float(np.abs(s - ref).max())
            times: dict[int, list[float]] = {r: [] for r in locs}
            for _ in range(a.repeat):
                for r, loc in locs.items():
                    t0 = time.perf_counter()
                    loc.log_likelihood(states[r], batch, poses)
                    times[r].append(time.perf_counter() - t0)
            for r in locs:
                rec = {"model": model, "k": k, "rows": r, "candidates_per_s": a.candidates / min(times[r]),
                       "rounds_candidates_per_s": [a.candidates / t for t in times[r]], "max_abs_diff": diff[r]}
                out["runs"].append(rec)
                print(f"{model:8s} k={k:2d} rows={r:5d}: {rec['candidates_per_s']:6.1f} candidates/s "
                      f"(rounds {', '.join(f'{c:.1f}' for c in rec['rounds_candidates_per_s'])}), "
                      f"max |diff| {diff[r]:.3g}", flush=True)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
