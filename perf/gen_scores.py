"""Which per-candidate score of a trained generative GQN localizes x, y best, on held-back train scenes.

For validation examples of the train split (never the test split), every x, y block centre of the coarse
search (25 x 25) is scored with z, yaw and pitch at the truth, by four rules: the posterior-mean ELBO (what the
plugin returns), its reconstruction term alone, minus its KL alone, and the reconstruction of the prior-mean
image (no target seen). For each rule and temperature it prints the mean log-probability of the true block
(uniform: log 1/625 = -6.44) and the mean squared x, y error of the best block (the ML estimate).

    python perf/gen_scores.py --checkpoint runs/gen/last.pt --model gen --data data/d6000 --examples 40
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from baselines.gqn.checkpoint import load
from baselines.gqn.data import TrainData
from baselines.gqn.models import build
from baselines.gqn.nets.draw import normal_loglik
from baselines.gqn.presets import Sizes
from benchmark.grids import X
from benchmark.search import XY_BLOCK
from walker.labels import to_model_vector


def block_centres() -> np.ndarray:
    nb = X.n // XY_BLOCK
    bc = X.lo + (np.arange(nb) + 0.5) * XY_BLOCK * X.width
    gx, gy = np.meshgrid(bc, bc, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], 1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--model", default="gen")
    ap.add_argument("--data", required=True)
    ap.add_argument("--examples", type=int, default=40)
    ap.add_argument("--k", type=int, nargs="+", default=[5, 20])
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    blob = load(a.checkpoint, a.model, None)
    net = build(a.model, Sizes.from_dict(blob["config"]["sizes"]))
    net.load_state_dict(blob["model"])
    net.eval()
    sigma = float(blob["config"].get("sigma_end", 0.3))
    data = TrainData(a.data, val_scenes=int(blob["config"].get("val_scenes", 100)))
    cand = block_centres()
    m = len(cand)
    out = {}
    for k in a.k:
        b = data.batch(12345, k, a.examples, k, validation=True)
        rules: dict[str, list[np.ndarray]] = {"elbo": [], "recon": [], "neg_kl": [], "prior_recon": []}
        for e in range(a.examples):
            p5 = np.repeat(b.poses5[e, -1][None], m, 0)
            p5[:, :2] = cand
            q = torch.from_numpy(to_model_vector(p5.astype(np.float32)))
            ci, cp, t = b.context_images[e:e + 1], b.context_poses[e:e + 1], b.target_image[e:e + 1]
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
                prep = net.prepare(ci, cp, t)
                ll, kl = net.elbo_terms(prep, q, t, sigma, m)
                prior = net.sample(ci, cp, q, m, noise=False)
            rec = ll.double().numpy()
            nkl = -kl.sum(1).double().numpy()
            rules["elbo"].append(rec + nkl)
            rules["recon"].append(rec)
            rules["neg_kl"].append(nkl)
            rules["prior_recon"].append(normal_loglik(t.repeat(m, 1, 1, 1), prior.float(), sigma).double().numpy())
        truth = b.poses5[:, -1, :2]
        tb = np.argmin(((cand[None] - truth[:, None]) ** 2).sum(-1), 1)   # the true block (nearest centre)
        res = {}
        for name, rows in rules.items():
            s = np.stack(rows)
            best = cand[np.argmax(s, 1)]
            mse = float(((best - truth) ** 2).sum(1).mean())
            spread = float(np.mean(s.max(1) - s.min(1)))
            lp = {}
            for temp in (1.0, 3.0, 10.0, 30.0, 100.0):
                z = s / temp
                z = z - z.max(1, keepdims=True)
                logp = z - np.log(np.exp(z).sum(1, keepdims=True))
                lp[temp] = float(logp[np.arange(len(s)), tb].mean())
            res[name] = {"ml_mse": mse, "range_nats": spread, "block_logp_by_T": lp}
            print(f"k={k:2d} {name:12s} ml_mse {mse:.3f} range {spread:8.1f}  logp(T) " +
                  " ".join(f"{t:g}:{v:.2f}" for t, v in lp.items()), flush=True)
        res["uniform"] = {"ml_mse_centre": float((truth ** 2).sum(1).mean()), "block_logp": float(-np.log(m))}
        print(f"k={k:2d} uniform      centre mse {res['uniform']['ml_mse_centre']:.3f} logp {-np.log(m):.2f}")
        out[k] = res
    print(json.dumps(out))


if __name__ == "__main__":
    main()
