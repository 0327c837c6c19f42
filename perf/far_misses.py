"""The far-miss diagnostic (:mod:`baselines.gqn.far_misses`) of a generative model, from its recorded searches of
validation episodes.

    .venv/bin/python perf/search_modes.py record --model gen_att --data data/d6000 --validation --episodes 30 \
        --config '{"precision": "fp32"}' --out perf/results/far_misses/gen_att_rank10_val.npz
    .venv/bin/python perf/far_misses.py perf/results/far_misses/gen_att_rank10_val.npz \
        --out perf/results/far_misses/gen_att_rank10.json

A recording holds the raw ELBO (temperature 1, whatever the bundle carries): the margins and curves are in nats
of the model's own likelihood.

The cheap form (1/16 of the candidates, no yaw): ``record ... --lattice 4``, or ``--lattice 4`` here to judge a
full recording the same way (to compare the two forms on the same episodes).

The recording holds the raw ELBO (temperature 1) of every x, y cell, so margins are in nats of the model's own
likelihood. Prints per k the far-miss rate, the misses' median distance to the nearest context position, the
mean ELBO margin, the mean ELBO by distance to the nearest context position (less the nearest bin's) and the
verdict; ``--out`` also keeps every episode's row.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from baselines.gqn.far_misses import BINS, MAX_FAR, episode, lattice, summarize
from benchmark.grids import X


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--max-far", type=float, default=MAX_FAR)
    ap.add_argument("--lattice", type=int, default=0,
                    help="judge a full recording as if only every N-th cell and the truth's were scored")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    r = np.load(a.recording)
    if "split" not in r or str(r["split"]) != "validation":
        raise SystemExit(f"{a.recording} is not a recording of validation episodes (record with --validation)")
    rows, ks = [], []
    for e in range(len(r["keys"])):
        k = int(r["k"][e])
        xy = r["xy"][e][:X.n, :X.n]
        if a.lattice:
            xy = lattice(xy, r["truth"][e], a.lattice)
        rows.append({"key": str(r["keys"][e]), "k": k, **episode(xy, r["truth"][e], r["context"][e][:k])})
        ks.append(k)
    summary = summarize(rows, ks, a.max_far)
    labels = [f"{lo:g}-{hi:g}" for lo, hi in zip(BINS[:-1], BINS[1:], strict=True)]
    print(f"{r['model']} on {r['data']} (validation): {len(rows)} episodes")
    print("| k | episodes | far-miss rate | misses' median to context | mean margin (nats) | "
          + " | ".join(f"ELBO at {x}" for x in labels) + " | passes |")
    print("|---|---|---|---|---|" + "---|" * len(labels) + "---|")
    for k, s in summary.items():
        med = s["misses_median_to_context"]
        cells = " | ".join("n/a" if c is None else f"{c:+.1f}" for c in s["curve"])
        print(f"| {k} | {s['episodes']} | {s['far_miss_rate']:.2f} | {'n/a' if med is None else f'{med:.2f}'} | "
              f"{s['margin_mean']:.1f} | {cells} | {s['passes']} |")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"model": str(r["model"]), "data": str(r["data"]), "summary": summary,
                                     "episodes": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
