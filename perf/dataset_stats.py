"""Statistics for the dataset card (docs/dataset.md) from a generated dataset folder.

    .venv/bin/python perf/dataset_stats.py data/card

Reports biomes and lighting per scene, rejections, underwater frames, raw and normalized pose ranges, the
fraction of frames whose normalized x, y (and z) fall inside [-1, 1], per-scene extents, and bytes per frame.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

from walker.reader import WalkDataset


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    a = ap.parse_args()
    ds = WalkDataset(a.data)
    man = ds.manifest
    biomes, lights = Counter(), Counter()
    norm, raw, ext, under = [], [], [], 0
    for split in ("train", "test"):
        for i in range(ds.num_scenes(split)):
            h = ds.scene_fields(split, i)
            biomes[h["biome"].decode()] += 1
            lights[h["lighting"].decode()] += 1
            p = h["poses"]
            r = h["poses_raw"]
            norm.append(p)
            raw.append(r)
            ext.append(np.ptp(r[:, :3], axis=0))
            under += int(h["underwater"].sum())
    norm, raw, ext = np.stack(norm), np.stack(raw), np.stack(ext)
    n_frames = norm.shape[0] * norm.shape[1]
    inside_xy = np.mean(np.all(np.abs(norm[..., :2]) <= 1, axis=-1))
    inside_xyz = np.mean(np.all(np.abs(norm[..., :3]) <= 1, axis=-1))
    scenes_inside = np.mean(np.all(np.abs(norm[..., :3]) <= 1, axis=(-1, -2)))
    rej = man["rejected"]
    attempts = sum(rej.values()) + ds.config.scenes
    q = [1, 5, 50, 95, 99]
    out = {
        "scenes": ds.config.scenes, "frames": n_frames, "splits": {k: v["scenes"] for k, v in man["splits"].items()},
        "biome_at_start": dict(biomes.most_common()), "lighting": dict(lights.most_common()),
        "rejected_walks": rej, "rejection_rate": round(sum(rej.values()) / attempts, 4),
        "underwater_frame_fraction": round(under / n_frames, 4),
        "frames_inside_unit_xy": round(float(inside_xy), 4), "frames_inside_unit_xyz": round(float(inside_xyz), 4),
        "scenes_entirely_inside_unit_xyz": round(float(scenes_inside), 4),
        "normalized_percentiles": {c: dict(zip(map(str, q), np.percentile(norm[..., k], q).round(3).tolist(), strict=True))
                                   for k, c in enumerate("xyz")},
        "scene_extent_blocks_percentiles": {c: dict(zip(map(str, q), np.percentile(ext[:, k], q).round(1).tolist(), strict=True))
                                            for k, c in enumerate("xyz")},
        "raw_z_range": [round(float(raw[..., 2].min()), 1), round(float(raw[..., 2].max()), 1)],
        "yaw_range": [round(float(raw[..., 3].min()), 1), round(float(raw[..., 3].max()), 1)],
        "pitch_range": [round(float(raw[..., 4].min()), 1), round(float(raw[..., 4].max()), 1)],
        "pitch_mean": round(float(raw[..., 4].mean()), 2),
        "bytes": man["bytes"], "bytes_per_frame": round(man["bytes"] / n_frames),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
