"""Benchmark harness speed: time per episode of each built-in, the harness's share, and the candidate poses
per second that the generative grid search feeds a plugin.

    .venv/bin/python perf/bench.py --data data/card

Each model runs the full protocol (k = 5, 10, 20 over the test split) into a temporary folder, without
figures. ``model`` is time inside the plugin's calls; ``harness`` is the rest of the wall time (what loading,
validation, scoring and writing add beyond what overlaps the plugin's work), and "harness share" is
harness / model: how much the harness adds to a run of that model.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from benchmark.harness import run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--episodes", type=int, default=None)
    a = ap.parse_args()
    runs = [("uniform", "full"), ("context_prior", "full"), ("nearest_image", "full"), ("nearest_view", "full"),
            ("nearest_view", "coarse")]
    print("| model | search | episodes | total s | model s | harness s | model ms/episode | harness ms/episode | "
          "harness share | candidates/s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for model, search in runs:
        with tempfile.TemporaryDirectory() as d:
            res = json.loads(Path(run(model, a.data, out=d, episodes=a.episodes, search=search, figures=0)).read_text())
        t = res["timing"]
        n = t["episodes_scored_now"]
        cps = f"{t['candidates_per_s']:,.0f}" if t.get("candidates_per_s") else "-"
        srch = search if model == "nearest_view" else "-"
        share = t["harness_s"] / t["model_s"] if t["model_s"] > 0 else float("inf")
        print(f"| {model} | {srch} | {n} | {t['total_s']:.2f} | {t['model_s']:.2f} | {t['harness_s']:.2f} | "
              f"{1e3 * t['model_s'] / n:.2f} | {1e3 * t['harness_s'] / n:.2f} | {share:.1%} | {cps} |")


if __name__ == "__main__":
    main()
