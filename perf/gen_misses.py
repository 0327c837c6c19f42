"""Where a localizer's ML x, y estimate lands when it misses: read from a run's per-episode records.

    .venv/bin/python perf/gen_misses.py results/i1/gen_att/gen_att/results.json --data data/d6000

Per k: the share of episodes whose ML x, y cell is within ``--hit`` (normalized units) of the truth, the
share of xy_mse those hits carry, and for the misses, the median distance from the estimate to the nearest
context position and the share of misses on the grid's outer ring of blocks (the 4 cells nearest the edge).
A model whose misses sit at the grid's edge, far from every context pose, has a likelihood that is wrong
where it never saw a target; one whose misses sit on other context poses confuses places.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from benchmark.episodes import EpisodeSource, EpisodeSpec
from benchmark.grids import X


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--hit", type=float, default=0.15)
    a = ap.parse_args()
    res = json.loads(a.results.read_text())
    if not res.get("episodes"):
        raise SystemExit(f"{a.results} holds no per-episode records")
    src = EpisodeSource(a.data)
    edge = 1.0 - 4 * X.width
    out = {}
    for k in sorted({e["k"] for e in res["episodes"]}):
        eps = [e for e in res["episodes"] if e["k"] == k]
        specs = [EpisodeSpec(k=k, scene=e["scene"], context=tuple(e["context"]), target=e["target"]) for e in eps]
        ctx = src.poses(specs)[:, :-1, :2]
        est = np.array([e["xy_est"] for e in eps])
        truth = np.array([e["truth"][:2] for e in eps])
        err = np.hypot(*(est - truth).T)
        sq = np.array([e["xy_sqerr"] for e in eps])
        hit = err <= a.hit
        near_ctx = np.min(np.hypot(*(ctx - est[:, None]).transpose(2, 0, 1)), axis=1)
        at_edge = np.max(np.abs(est), axis=1) > edge
        miss = ~hit
        out[str(k)] = {"episodes": len(eps), "hits": float(hit.mean()), "xy_mse": float(sq.mean()),
                       "xy_mse_of_hits_share": float(sq[hit].sum() / max(sq.sum(), 1e-12)),
                       "miss_median_dist_to_context": float(np.median(near_ctx[miss])) if miss.any() else None,
                       "misses_at_edge": float(at_edge[miss].mean()) if miss.any() else None}
        r = out[str(k)]
        print(f"k = {k:2d}: {r['hits']:.0%} within {a.hit} of the truth; misses: median "
              f"{r['miss_median_dist_to_context'] or 0:.2f} from the nearest context position, "
              f"{r['misses_at_edge'] or 0:.0%} on the grid's edge ({len(eps)} episodes, xy_mse {r['xy_mse']:.3f})")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
