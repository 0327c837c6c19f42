"""bf16 against fp32 in a generative model's grid search: do the two precisions pick the same cell, and how far
apart are their log-probabilities of the truth? Runs the benchmark twice on the same checkpoint and episodes
(``precision`` bf16, then fp32) and compares the per-episode results.

    .venv/bin/python perf/gqn_precision.py --model gen --checkpoint runs/gen/last.pt --data data/ \\
        --episodes 20 --search coarse
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmark.harness import BenchConfig, run
from benchmark.search import MODES


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="gen")
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--data", default="data")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--search", default="coarse", choices=MODES)
    ap.add_argument("--preset", default="small")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    res, secs = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for prec in ("bf16", "fp32"):
            t0 = time.perf_counter()
            path = run(BenchConfig(a.model, a.data, out=Path(tmp) / prec, episodes=a.episodes, checkpoint=a.checkpoint,
                                   config={"preset": a.preset, "precision": prec}, figures=0, search=a.search))
            secs[prec] = time.perf_counter() - t0
            res[prec] = json.loads(Path(path).read_text())["episodes"]
    b, f = res["bf16"], res["fp32"]
    assert [e["key"] for e in b] == [e["key"] for e in f]
    same_xy = np.mean([e1["xy_est"] == e2["xy_est"] for e1, e2 in zip(b, f, strict=True)])
    same_yaw = np.mean([e1["yaw_est"] == e2["yaw_est"] for e1, e2 in zip(b, f, strict=True)])
    d_xy = np.abs([e1["xy_logp_true"] - e2["xy_logp_true"] for e1, e2 in zip(b, f, strict=True)])
    d_yaw = np.abs([e1["yaw_logp_true"] - e2["yaw_logp_true"] for e1, e2 in zip(b, f, strict=True)])
    cells = np.array([np.max(np.abs(np.subtract(e1["xy_est"], e2["xy_est"]))) / 0.02 for e1, e2 in zip(b, f, strict=True)])
    ycells = np.array([abs((e1["yaw_est"] - e2["yaw_est"] + 180) % 360 - 180) for e1, e2 in zip(b, f, strict=True)])
    rep = {"model": a.model, "checkpoint": a.checkpoint, "episodes": len(b), "search": a.search,
           "same_xy_cell": float(same_xy), "same_yaw_cell": float(same_yaw),
           "xy_cells_apart_median": float(np.median(cells)), "xy_within_2_cells": float(np.mean(cells <= 2)),
           "yaw_degrees_apart_median": float(np.median(ycells)), "yaw_within_2_degrees": float(np.mean(ycells <= 2)),
           "xy_logp_true_absdiff_median": float(np.median(d_xy)), "xy_logp_true_absdiff_max": float(d_xy.max()),
           "yaw_logp_true_absdiff_median": float(np.median(d_yaw)), "yaw_logp_true_absdiff_max": float(d_yaw.max()),
           "seconds": secs}
    print(json.dumps(rep, indent=1))
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(rep, indent=1))


if __name__ == "__main__":
    main()
