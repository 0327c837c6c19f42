"""How honest the progress bar's ETA is on a generative run, with the batch plan in k order and interleaved.

    .venv/bin/python perf/eta_replay.py perf/results/search_modes/gen_att_small_match_d6000*.npz \
        --temperature perf/results/search_modes/gen_att_small_match_calibration.json \
        --out perf/results/eta_replay_gen_att.json

Each recorded episode's refined search is replayed through the harness's own search code (as
``perf/search_modes.py compare`` does) to get the candidates it asks for. The used-by run, the 1000 test
scenes per k, is then simulated with scene s of each k costing what recorded episode s mod N of that k
cost: batch n goes to x, y host n mod ``--hosts`` (as ``benchmark.hosts.SearchHosts`` assigns it), each host
scoring ``--rate`` / ``--hosts`` candidates per second, the episode's yaw candidates counted with its x, y
ones. The completions drive the run's own progress bar (``mcloc.progress``'s tqdm settings) on a simulated
clock; the table gives the finish time the bar shows (elapsed + its ETA) at several moments, against the
simulated run's true total. The ratios do not depend on ``--rate`` (the default is the bundled ``gen_att``'s
337 candidates per second on an EPYC of family 23, model 49, docs/benchmark.md).
"""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

import numpy as np
from search_modes import Lookup, load_recordings, temperature_of  # perf/ is the script's folder
from tqdm import tqdm

from benchmark.episodes import EpisodeBatch, EpisodeSpec
from benchmark.pipeline import batch_plan
from benchmark.search import SearchStats, conditioning_of, search_scores
from mcloc.progress import SMOOTHING

CONTEXTS = (5, 10, 20)


def refined_costs(paths: list[Path], temperature: str | None) -> dict[int, list[int]]:
    """Candidates the refined search asks for, per recorded episode, by k (recorded order)."""
    r = load_recordings(paths)
    out: dict[int, list[int]] = {k: [] for k in CONTEXTS}
    for e, k in enumerate(r["k"]):
        t = temperature_of(temperature, int(k))
        truth = np.array([r["truth"][e]])
        loc = Lookup([r["xy"][e] / t], [r["yaw"][e] / t], truth, r["xs"], r["yaws"])
        img = np.zeros((1, 1, 3, 2, 2), np.float32)
        st = SearchStats()
        search_scores(loc, EpisodeBatch.of(img, np.zeros((1, 1, 5)), img[:, 0], [f"e{e}"]), conditioning_of(truth),
                      "refined", stats=st)
        out[int(k)].append(st.candidates)
    return out


def finish_times(plan: list[list[EpisodeSpec]], costs: dict[int, list[int]], hosts: int, rate: float) -> list[float]:
    """Each batch's completion time (s), batch n on host n mod ``hosts``."""
    busy = [0.0] * hosts
    done = []
    for n, part in enumerate(plan):
        h = n % hosts
        busy[h] += sum(costs[s.k][s.scene % len(costs[s.k])] for s in part) / (rate / hosts)
        done.append(busy[h])
    return done


def bar_estimates(plan: list[list[EpisodeSpec]], ends: list[float], at: list[float]) -> list[float | None]:
    """The finish time (elapsed + ETA) the bar shows at each time in ``at``."""
    clock = [0.0]
    bar = tqdm(total=sum(len(p) for p in plan), unit="episode", smoothing=SMOOTHING, file=io.StringIO(), mininterval=0,
               miniters=1)
    bar._time = lambda: clock[0]  # the bar's own rate and ETA arithmetic, on the simulated clock
    bar.start_t = bar.last_print_t = 0.0
    shown: list[float | None] = [None] * len(at)
    for t, part in sorted(zip(ends, plan, strict=True), key=lambda x: x[0]):
        for i, a in enumerate(at):
            if a <= t and shown[i] is None and bar.n:  # what the bar says at time a: its state after the last update
                d = bar.format_dict
                rate = d["rate"] or d["n"] / max(d["elapsed"], 1e-9)
                shown[i] = a + (d["total"] - d["n"]) / rate
        clock[0] = t
        bar.update(len(part))
    bar.close()
    return shown


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", type=Path, nargs="+")
    ap.add_argument("--temperature", default=None, help="as for perf/search_modes.py compare")
    ap.add_argument("--scenes", type=int, default=1000, help="test scenes per k in the simulated run")
    ap.add_argument("--hosts", type=int, default=2, help="x, y search hosts")
    ap.add_argument("--rate", type=float, default=337.0, help="candidates per second, all hosts together")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    costs = refined_costs(a.recording, a.temperature)
    specs = [EpisodeSpec(k, s, (0,), 1) for k in CONTEXTS for s in range(a.scenes)]
    interleaved = batch_plan(specs, 1)
    k_order = [[s] for s in specs]
    minutes = [1, 5, 30, 120]
    res = {"recorded_per_k": {k: len(v) for k, v in costs.items()},
           "mean_candidates_per_k": {k: float(np.mean(v)) for k, v in costs.items()}, "rate": a.rate,
           "hosts": a.hosts, "scenes": a.scenes, "plans": {}}
    print("refined candidates per episode, mean: " + ", ".join(f"k = {k}: {v:.0f}"
                                                                for k, v in res["mean_candidates_per_k"].items()))
    print("| plan | true total (h) | " + " | ".join(f"shown at {m} min" for m in minutes)
          + " | shown at 25% / 50% / 75% of the time |")
    print("|---|---|" + "---|" * (len(minutes) + 1))
    for name, plan in (("k order", k_order), ("interleaved", interleaved)):
        ends = finish_times(plan, costs, a.hosts, a.rate)
        total = max(ends)
        at = [60.0 * m for m in minutes] + [total * f for f in (0.25, 0.5, 0.75)]
        shown = bar_estimates(plan, ends, at)
        ratios = [None if v is None else v / total for v in shown]
        res["plans"][name] = {"total_s": total, "at_s": at, "shown_finish_s": shown, "shown_over_true": ratios}
        cells = [("-" if r is None else f"{r:.2f}") for r in ratios]
        print(f"| {name} | {total / 3600:.1f} | " + " | ".join(cells[:len(minutes)]) + " | "
              + " / ".join(cells[len(minutes):]) + " |")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
