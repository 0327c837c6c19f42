"""How many benchmark targets the x, y grid covers in the episode frame, for candidate position scales.

    .venv/bin/python perf/frame_coverage.py --data data/ --scales 20,25,30,40

For each context size, over the protocol's episodes (seed 0) of the test split, prints the fraction of
targets whose x or y falls outside [-1, 1] (and z outside [-1, 1]) when positions are centred on the mean
of the context positions and divided by the scale (protocol v2), beside the dataset's own normalization
(centred on all frames of the scene, 20 blocks; protocol v1).
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmark.episodes import episode_specs
from walker.labels import episode_frame
from walker.reader import WalkDataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--scales", default="20,25,30,40")
    ap.add_argument("--seeds", type=int, default=1, help="protocol seeds 0..N-1 pooled (more episodes per k)")
    args = ap.parse_args()
    ds = WalkDataset(args.data)
    raw, norm = ds.split_poses(args.split, raw=True), ds.split_poses(args.split).astype(np.float64)
    n = raw.shape[0]
    print(f"{args.data}: {n} {args.split} scenes x {args.seeds} seed(s); dataset position_scale {ds.position_scale}")
    print("| frame | k | x,y outside | z outside | max |x|,|y| |")
    print("|---|---|---|---|---|")
    for k in (5, 10, 20):
        specs = [s for seed in range(args.seeds) for s in episode_specs(n, ds.config.frames, (k,), seed)]
        scenes = np.array([s.scene for s in specs])
        frames = np.array([[*s.context, s.target] for s in specs])
        t = norm[scenes, frames[:, -1]]
        out = (np.abs(t[:, :2]) >= 1).any(1)
        print(f"| v1 (scene centre, {ds.position_scale:g}) | {k} | {out.mean():.2%} | {(np.abs(t[:, 2]) >= 1).mean():.2%} "
              f"| {np.abs(t[:, :2]).max():.2f} |")
        for s in (float(v) for v in args.scales.split(",")):
            e = episode_frame(raw[scenes[:, None], frames], k, s)[:, -1]
            out = (np.abs(e[:, :2]) >= 1).any(1)
            print(f"| v2 (context mean, {s:g}) | {k} | {out.mean():.2%} | {(np.abs(e[:, 2]) >= 1).mean():.2%} "
                  f"| {np.abs(e[:, :2]).max():.2f} |")


if __name__ == "__main__":
    main()
