"""A likelihood hypothesis for the generative far misses, measured on validation episodes: the importance-weighted
score with K posterior samples (the plugins' ``"score": "iwae"``) against the posterior-mean ELBO, through the
coarse search.

    OMP_NUM_THREADS=1 .venv/bin/python perf/iwae_probe.py --data data/d6000 --episodes 15 --contexts 5 \\
        --out perf/results/far_misses/iwae_k5.json

Per episode (the run's held-back train scenes, as ``mcloc-train calibrate`` draws them; never the test split) and
score: whether the ML x, y cell is a far miss (more than 0.15 from the truth, the far-miss diagnostic's
threshold), the margin in nats (the ML cell's log-probability minus the truth cell's) and the truth's xy_logp
at the bundle's temperature. The ELBO rows use the same episodes and search.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from baselines.gqn.calibrate import validation_specs
from benchmark.episodes import POSITION_SCALE, EpisodeSource
from benchmark.metrics import score_batch
from benchmark.plugins import make_localizer
from benchmark.search import conditioning_of, search_scores
from mcloc.precision import cpu_model

FAR = 0.15


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="gen_att")
    ap.add_argument("--episodes", type=int, default=15)
    ap.add_argument("--contexts", default="5,20")
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    ks = tuple(int(k) for k in a.contexts.split(","))
    locs = {score: make_localizer(a.model, {"precision": "fp32", "score": score, "samples": a.samples})
            for score in ("elbo", "iwae")}
    src = EpisodeSource(a.data, split="train")
    n_val = int(locs["elbo"].trained_on["val_scenes"])  # type: ignore[attr-defined]
    specs = validation_specs(src.n_scenes - n_val, n_val, src.frames, a.episodes, ks)
    rows: dict[str, dict[str, list[float]]] = {}
    seconds = {s: 0.0 for s in locs}
    for spec in specs:
        batch, poses = src.batch([spec]), src.poses([spec])
        truth = poses[:, -1]
        for score, loc in locs.items():
            t = time.perf_counter()
            belief = search_scores(loc, batch, conditioning_of(truth), "coarse").belief()
            seconds[score] += time.perf_counter() - t
            rec = score_batch(belief, truth, poses[:, :-1], POSITION_SCALE)[0]
            row = rows.setdefault(f"{score} k={spec.k}", {"far": [], "margin": [], "xy_logp": [], "xy_mse": []})
            row["far"].append(float(np.sqrt(rec["xy_sqerr"]) > FAR))
            row["margin"].append(float(belief.xy[0].max() - rec["xy_logp_true"]))
            row["xy_logp"].append(float(rec["xy_logp_true"]))
            row["xy_mse"].append(float(rec["xy_sqerr"]))
    out = {name: {m: float(np.mean(v)) for m, v in r.items()} | {"episodes": len(r["far"])} for name, r in rows.items()}
    print(f"{a.model}, {cpu_model()}, coarse search, {a.samples} samples; seconds {seconds}")
    print("| score, k | far-miss rate | mean margin (nats) | xy_logp | xy_mse | episodes |")
    print("|---|---|---|---|---|---|")
    for name in sorted(out, key=lambda n: (int(n.split("k=")[1]), n)):
        v = out[name]
        print(f"| {name} | {v['far']:.2f} | {v['margin']:.2f} | {v['xy_logp']:.3f} | {v['xy_mse']:.3f} | "
              f"{v['episodes']} |")
    if a.out:
        a.out.write_text(json.dumps({"rows": out, "seconds": seconds, "cpu": cpu_model(), "samples": a.samples,
                                     "episodes_per_k": a.episodes, "model": a.model}, indent=1) + "\n")


if __name__ == "__main__":
    main()
