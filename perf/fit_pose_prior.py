"""Fit the MAP rows' pose prior (:mod:`baselines.pose_prior`) on a dataset's train split, never its test split.

    .venv/bin/python perf/fit_pose_prior.py --data data/d6000 --out perf/results/pose_prior.json

Episodes are drawn as the protocol draws them (k context frames and a target from one walk), from the train
scenes that training does not hold back for validation (the first ``n_train - --val-scenes``), with a seed
other than the protocol's. The prior is fitted per context size (``prior``: the table the MAP plugins read)
and, for comparison, once over all sizes (``shared``); the JSON holds both, the mean log-probability of the
true cell of each, and ``context_prior``'s defaults scored on the same episodes.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from baselines.context_prior import ContextPrior
from baselines.pose_prior import PosePrior, fit_prior
from benchmark.episodes import EpisodeSource, episode_specs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--contexts", default="5,10,20")
    ap.add_argument("--episodes", type=int, default=2000, help="train scenes per context size")
    ap.add_argument("--val-scenes", type=int, default=100, help="the last scenes of the train split, left out")
    ap.add_argument("--seed", type=int, default=1, help="episode seed (the protocol's is 0)")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    t0 = time.perf_counter()
    ks = tuple(int(k) for k in a.contexts.split(","))
    src = EpisodeSource(a.data, split="train")
    n = src.n_scenes - a.val_scenes
    specs = episode_specs(n, src.frames, ks, a.seed, a.episodes)
    per_k = {}
    ctx_all, truth_all = [], []
    for k in ks:
        poses = src.poses([s for s in specs if s.k == k])
        ctx, truth = poses[:, :-1], poses[:, -1]
        prior, obj = fit_prior([(ctx, truth)])
        per_k[str(k)] = {"prior": asdict(prior), "fitted": obj, "episodes": len(truth)}
        ctx_all.append(ctx)
        truth_all.append(truth)
    prior, obj = fit_prior(list(zip(ctx_all, truth_all, strict=True)))
    d = ContextPrior.default_config
    default = PosePrior(d["sigma_xy"], d["kappa_yaw"], d["floor"], d["floor"])
    scored = {str(k): {"per_k": per_k[str(k)]["fitted"], "shared": _score(prior, c, t),
                       "context_prior_defaults": _score(default, c, t)}
              for k, c, t in zip(ks, ctx_all, truth_all, strict=True)}
    table = {k: v["prior"] for k, v in per_k.items()}
    out = {"prior": table, "shared": {"prior": asdict(prior), "fitted": obj}, "per_k": per_k, "scored": scored,
           "data": str(a.data),
           "fingerprint": src.fingerprint, "train_scenes": [0, n - 1], "seed": a.seed, "contexts": list(ks),
           "seconds": time.perf_counter() - t0}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({"prior": out["prior"], "scored": scored}, indent=1))


def _score(p: PosePrior, ctx: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    return {"xy_logp": float(np.mean(p.log_xy(ctx, truth[:, None, :2]))),
            "yaw_logp": float(np.mean(p.log_yaw(ctx, truth[:, None, 3])))}


if __name__ == "__main__":
    main()
