"""End-to-end dataset generation speed and worker memory: ``mcloc-gen`` at 128 x 128.

    .venv/bin/python perf/gen.py --scenes 100 --workers 2

Runs the real generator (the library call behind ``mcloc-gen``) into a temporary folder and reports
frames/s end to end (process pool start, rendering, compression, shard writing, checksums), the peak RSS
of any worker, bytes per frame, and the rejection counts.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

from walker.config import GenConfig
from walker.generate import generate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", default=None, help="write the dataset here instead of a temporary folder")
    a = ap.parse_args()
    cfg = GenConfig(scenes=a.scenes, size=a.size, seed=a.seed)
    with tempfile.TemporaryDirectory() as tmp:
        out = a.keep or os.path.join(tmp, "data")
        t = time.perf_counter()
        s = generate(cfg, out, workers=a.workers)
        wall = time.perf_counter() - t
    frames = s.frames_generated
    res = {"machine": f"{platform.machine()} {os.cpu_count()} cores", "scenes": a.scenes, "workers": a.workers,
           "size": a.size, "frames": frames, "wall_s": round(wall, 1), "frames_per_s": round(frames / wall, 1),
           "peak_worker_rss_mib": round(s.peak_worker_rss_mb), "bytes_per_frame": round(s.bytes / frames),
           "rejected": s.rejected, "full_dataset_minutes_at_this_rate": round(600_000 / (frames / wall) / 60, 1)}
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
