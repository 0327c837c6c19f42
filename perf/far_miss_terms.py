"""What wins a far miss: the ELBO at the ML cell and at the truth split into its reconstruction and KL terms.

    .venv/bin/python perf/far_miss_terms.py perf/results/far_misses/gen_att_val.npz \
        --checkpoint baselines/gqn/weights/gen_att-small_match.pt --preset small_match

For the far misses (ML cell more than 0.15 from the truth) of a validation recording (``perf/search_modes.py
record --validation``, full or ``--lattice``), the first ``--episodes`` per k: the ML cell's reconstruction
log-likelihood and KL less the truth cell's, posterior means, as the plugin scores them at temperature 1.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from baselines.gqn.calibrate import validation_specs
from baselines.gqn.far_misses import FAR, episode
from benchmark.episodes import EpisodeSource
from benchmark.grids import X
from benchmark.harness import make_localizer
from walker.labels import to_model_vector


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--preset", required=True)
    ap.add_argument("--episodes", type=int, default=10, help="far misses per k")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    r = np.load(a.recording)
    model = str(r["model"])
    loc = make_localizer(model, {"preset": a.preset, "precision": "fp32", "temperature": 1.0}, "cpu", a.checkpoint)
    src = EpisodeSource(str(r["data"]), split="train")
    n_val = int(loc.trained_on["val_scenes"])  # type: ignore[attr-defined]
    per_k = int(np.unique(r["k"], return_counts=True)[1].max())   # the episodes per k the recording drew
    pool = {s.key(): s for s in validation_specs(src.n_scenes - n_val, n_val, src.frames, per_k)}
    terms: dict[int, list[list[float]]] = {}
    for e in range(len(r["keys"])):
        k = int(r["k"][e])
        d = episode(r["xy"][e][:X.n, :X.n], r["truth"][e], r["context"][e][:k])
        if d["ml_to_truth"] <= FAR or len(terms.setdefault(k, [])) >= a.episodes:
            continue
        s = pool[str(r["keys"][e])]
        batch, truth = src.batch([s]), src.poses([s])[:, -1]
        cand = np.repeat(truth[:, None], 2, 1)
        cand[0, 1, :2] = d["ml_xy"]
        with torch.no_grad():
            st = loc.encode(batch)  # type: ignore[attr-defined]
            q = loc._tensor(to_model_vector(cand)).reshape(-1, 7)  # type: ignore[attr-defined]
            ll, kl = loc.net.elbo_terms(st["prepared"], q, st["target"], loc.sigma, 2)  # type: ignore[attr-defined]
        terms[k].append([float(ll[1] - ll[0]), float(kl.sum(1)[1] - kl.sum(1)[0])])
    out = {}
    print(f"{model} ({a.checkpoint}) on {r['data']} (validation): ML cell minus truth cell, far misses only")
    print("| k | far misses | reconstruction (nats) | KL (nats) | ELBO (nats) |\n|---|---|---|---|---|")
    for k in sorted(terms):
        v = np.array(terms[k]).reshape(-1, 2)
        out[str(k)] = {"episodes": len(v), "recon": float(v[:, 0].mean()), "kl": float(v[:, 1].mean())}
        print(f"| {k} | {len(v)} | {v[:, 0].mean():+.1f} | {v[:, 1].mean():+.1f} | {(v[:, 0] - v[:, 1]).mean():+.1f} |")
    if a.out:
        a.out.write_text(json.dumps({"model": model, "checkpoint": a.checkpoint, "per_k": out}, indent=1) + "\n")


if __name__ == "__main__":
    main()
