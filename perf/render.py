"""Measure world generation, meshing and rendering: ``python perf/render.py [--worlds 6] [--frames 60]``.

For each world: chunk generation and meshing time for the chunks within the view distance of a spawn point,
then the median time per frame while the camera turns on the spot (chunks already meshed), and the
triangles drawn. Run with ``LP_NUM_THREADS=1`` for the one-core figure. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import numpy as np

from worldgen import Renderer, World
from worldgen.demo import spawn_pose
from worldgen.mesher import mesh_chunk


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--worlds", type=int, default=6)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--view-distance", type=float, default=None)
    a = ap.parse_args()
    cfg = {"size": a.size} | ({"view_distance": a.view_distance} if a.view_distance else {})
    r = Renderer(cfg)
    vd = r.config.view_distance
    print(f"platform={r.platform} size={a.size} view_distance={vd} LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', '-')}")
    print("| seed | lighting | chunks | gen ms/chunk | mesh ms/chunk | gen+mesh s | triangles | frame ms (median) |")
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for seed in range(a.worlds):
        w = World(seed)
        p = spawn_pose(w)
        n = w.chunk_size
        rr = int(math.ceil(vd / n))
        keys = [(cx, cy) for cx in range(-rr - 1, rr + 1) for cy in range(-rr - 1, rr + 1)
                if math.hypot(max(cx * n - p.x, 0, p.x - (cx + 1) * n), max(cy * n - p.y, 0, p.y - (cy + 1) * n)) <= vd]
        t0 = time.perf_counter()
        chunks = [w.chunk(*k) for k in keys]
        t1 = time.perf_counter()
        for ch in chunks:
            mesh_chunk(ch.padded, ch.grass_tint, ch.foliage_tint, w.lighting)
        t2 = time.perf_counter()
        for k in range(5):
            r.render(w, p.__class__(p.x, p.y, p.z, k * 72.0 - 180.0, 0.0))
        times, tris = [], []
        for k in range(a.frames):
            q = p.__class__(p.x, p.y, p.z, (k * 360.0 / a.frames) - 180.0, 10.0 * math.sin(k / 5))
            s = time.perf_counter()
            r.render(w, q)
            times.append(time.perf_counter() - s)
            tris.append(r.stats["triangles_drawn"])
        row = (seed, w.lighting.name, len(keys), (t1 - t0) / len(keys) * 1e3, (t2 - t1) / len(keys) * 1e3,
               t2 - t0, int(np.median(tris)), statistics.median(times) * 1e3)
        rows.append(row)
        print("| %d | %s | %d | %.2f | %.2f | %.2f | %d | %.1f |" % row)
    med = statistics.median(x[7] for x in rows)
    print(f"\nmedian frame {med:.1f} ms; median gen+mesh per spawn {statistics.median(x[5] for x in rows):.2f} s")
    r.close()


if __name__ == "__main__":
    main()
