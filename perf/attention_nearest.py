"""How much of an attention model's attention lands on the context image nearest the target, against chance.

    .venv/bin/python perf/attention_nearest.py --model gen_att --checkpoint runs/gen_att_m/last.pt \
        --data data/d6000 --episodes 200 --out perf/results/attention_nearest/gen_att.json

For the first ``--episodes`` test scenes per k (the protocol's episodes), the attention summed over layers
(as Figure 5 draws it: ``gen_att`` while drawing the target at its true pose, ``disc_att`` while localizing
it) is split per context image, and so is each layer's. The nearest context image is the one with the smallest pose distance
sqrt((dxy / 4 blocks)^2 + (dyaw / 35 degrees)^2), 35 degrees being half the camera's field of view. Per k it
prints and writes: the mean share of the attention on the nearest image, how often the most attended image is
the nearest one, and chance for both (1/k).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from baselines.gqn.figures import layer_weights, trained_network
from benchmark.episodes import POSITION_SCALE, EpisodeSource
from mcloc.precision import cpu_model
from walker.labels import to_model_vector

XY_SCALE_BLOCKS = 4.0
YAW_SCALE_DEG = 35.0


def nearest(poses: np.ndarray) -> np.ndarray:
    """Index of the context pose nearest the target's, per episode; ``poses`` (B, k + 1, 5), episode frame."""
    ctx, tgt = poses[:, :-1], poses[:, -1:]
    dxy = np.hypot(*(ctx[..., :2] - tgt[..., :2]).transpose(2, 0, 1)) * POSITION_SCALE
    dyaw = np.abs((ctx[..., 3] - tgt[..., 3] + 180.0) % 360.0 - 180.0)
    return np.argmin(np.hypot(dxy / XY_SCALE_BLOCKS, dyaw / YAW_SCALE_DEG), axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, choices=["gen_att", "disc_att"])
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the bundled checkpoint")
    ap.add_argument("--data", type=Path, default=Path("data"))
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--contexts", default="5,10,20")
    ap.add_argument("--batch", type=int, default=50)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    net = trained_network(a.model, a.checkpoint)
    src = EpisodeSource(a.data)
    t0 = time.perf_counter()
    per_k = {}
    for k in (int(x) for x in a.contexts.split(",")):
        specs = [s for s in src.specs((k,)) if s.k == k][: a.episodes]
        share, top, per_layer = [], [], []
        for i in range(0, len(specs), a.batch):
            part = specs[i:i + a.batch]
            batch, poses = src.batch(part), src.poses(part)
            t7 = torch.from_numpy(to_model_vector(poses[:, -1].astype(np.float32)))
            lw = layer_weights(a.model, net, batch, t7).sum((3, 4)).numpy()   # (L, B, k), each layer sums to 1
            mass = lw.sum(0) / lw.shape[0]
            near = nearest(poses)
            rows = np.arange(len(part))
            share.extend(mass[rows, near].tolist())
            per_layer.append(lw[:, rows, near])
            top.extend((np.argmax(mass, axis=1) == near).tolist())
        layers = np.concatenate(per_layer, axis=1).mean(1)
        per_k[str(k)] = {"episodes": len(share), "chance": 1.0 / k, "share_on_nearest": float(np.mean(share)),
                         "most_attended_is_nearest": float(np.mean(top)),
                         "share_on_nearest_per_layer": [round(float(x), 4) for x in layers]}
        r = per_k[str(k)]
        print(f"k = {k:2d}: share on the nearest image {r['share_on_nearest']:.3f} (per layer "
              f"{' / '.join(f'{x:.2f}' for x in layers)}), most attended is the nearest "
              f"{r['most_attended_is_nearest']:.3f} (chance {1 / k:.3f}, {len(share)} episodes)", flush=True)
    out = {"model": a.model, "checkpoint": str(a.checkpoint) if a.checkpoint else "bundled", "data": str(a.data),
           "fingerprint": src.fingerprint, "distance": {"xy_blocks": XY_SCALE_BLOCKS, "yaw_deg": YAW_SCALE_DEG},
           "per_k": per_k, "seconds": time.perf_counter() - t0, "cpu": cpu_model(), "platform": platform.platform()}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
