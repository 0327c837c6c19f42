"""How a generative model's full and coarse grid searches agree on the episodes both scored.

    .venv/bin/python perf/search_agreement.py results/t6/gen_full/gen/results.json \
        results/t4/gen_coarse/gen/results.json

Matches the two runs' episodes by key and prints, per context size and over all shared episodes: how many
pick the same x, y cell and the same yaw cell, the largest and mean absolute difference in the
log-probability of the true x, y and yaw cells, and each run's mean xy_mse and yaw_logp on those episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np


def _episodes(path: Path) -> dict[str, dict[str, Any]]:
    d = json.loads(path.read_text())
    return {e["key"]: e for e in d["episodes"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("full", type=Path)
    ap.add_argument("coarse", type=Path)
    a = ap.parse_args()
    full, coarse = _episodes(a.full), _episodes(a.coarse)
    shared = [k for k in full if k in coarse]
    if not shared:
        raise SystemExit("the two runs share no episode")
    print("| k | episodes | same x, y cell | same yaw cell | xy_logp diff max / mean | yaw_logp diff max / mean "
          "| xy_mse full / coarse | yaw_logp full / coarse |")
    print("|---|---|---|---|---|---|---|---|")
    groups = {str(k): [s for s in shared if full[s]["k"] == k] for k in sorted({full[s]["k"] for s in shared})}
    for name, keys in [*groups.items(), ("all", shared)]:
        f, c = [full[s] for s in keys], [coarse[s] for s in keys]
        same_xy = sum(x["xy_est"] == y["xy_est"] for x, y in zip(f, c, strict=True))
        same_yaw = sum(x["yaw_est"] == y["yaw_est"] for x, y in zip(f, c, strict=True))
        dxy = np.abs([x["xy_logp_true"] - y["xy_logp_true"] for x, y in zip(f, c, strict=True)])
        dyaw = np.abs([x["yaw_logp_true"] - y["yaw_logp_true"] for x, y in zip(f, c, strict=True)])

        def mean(rs: list[dict[str, Any]], field: str) -> float:
            return float(np.mean([r[field] for r in rs]))
        print(f"| {name} | {len(keys)} | {same_xy} | {same_yaw} | {dxy.max():.3f} / {dxy.mean():.3f} | "
              f"{dyaw.max():.3f} / {dyaw.mean():.3f} | {mean(f, 'xy_sqerr'):.3f} / {mean(c, 'xy_sqerr'):.3f} | "
              f"{mean(f, 'yaw_logp_true'):.3f} / {mean(c, 'yaw_logp_true'):.3f} |")


if __name__ == "__main__":
    main()
