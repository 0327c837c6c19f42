"""What the refined search costs a generative plugin at different likelihood temperatures.

    .venv/bin/python perf/refine_cost.py --model gen_att --checkpoint M.pt --config '{"preset": "small_match"}' \
        --data data/d6000 --episodes 2 --contexts 5,20 --temperatures 1,fit

For the first ``--episodes`` test scenes per k, the refined search (``mode="refined"``) of the plugin, once per
temperature (``fit``: the checkpoint's own), in this process and one thread: the candidates it scores per
episode against the full search's 10,360 and the coarse search's, and the seconds per episode. The refined
search scores more where the likelihood is rough at the block scale (benchmark/search.py): a flatter map (a
higher temperature) has smaller errors but more blocks with a real share of the mass.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from benchmark.episodes import EpisodeSource
from benchmark.grids import YAW, X, Y
from benchmark.harness import make_localizer
from benchmark.search import SearchStats, conditioning_of, search_scores
from mcloc.memory import keep_freed_memory
from mcloc.precision import cpu_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--config", default="{}")
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--contexts", default="5,10,20")
    ap.add_argument("--temperatures", default="1,fit")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    keep_freed_memory()
    src = EpisodeSource(a.data)
    full = X.n * Y.n + YAW.n
    rows = []
    for t in a.temperatures.split(","):
        cfg = json.loads(a.config)
        if t != "fit":
            cfg["temperature"] = float(t)
        loc = make_localizer(a.model, cfg, "cpu", a.checkpoint)
        for k in (int(x) for x in a.contexts.split(",")):
            specs = [s for s in src.specs((k,)) if s.k == k][: a.episodes]
            for mode in ("coarse", "refined"):
                st = SearchStats()
                t0 = time.perf_counter()
                for s in specs:  # one episode per call, as the cost is per episode
                    search_scores(loc, src.batch([s]), conditioning_of(src.poses([s])[:, -1]), mode, stats=st)
                sec = (time.perf_counter() - t0) / len(specs)
                used = loc._temperature(k) if hasattr(loc, "_temperature") else None
                rows.append({"temperature": t, "used": used, "k": k, "mode": mode, "episodes": len(specs),
                             "candidates_per_episode": st.candidates / len(specs),
                             "of_full": st.candidates / len(specs) / full, "seconds_per_episode": sec})
                r = rows[-1]
                shown = "?" if used is None else f"{used:.3g}"
                print(f"T {t} ({shown}) k = {k:2d} {mode:7s}: {r['candidates_per_episode']:.0f} candidates per "
                      f"episode ({r['of_full']:.3f} of the full search), {sec:.1f} s", flush=True)
    if a.out:
        a.out.write_text(json.dumps({"rows": rows, "cpu": cpu_model(), "model": a.model,
                                     "checkpoint": a.checkpoint}, indent=1) + "\n")


if __name__ == "__main__":
    main()
