"""Where the benchmark harness's own time goes, part by part, one thread, on the full protocol.

    .venv/bin/python perf/harness_parts.py --data data/bench1000

Prints the seconds per run of each part the harness does around a plugin (opening the split, drawing the
episodes, loading batches, checking beliefs, scoring, encoding the records as JSON, aggregating with
bootstrap CIs), for the beliefs of ``--model`` (default ``context_prior``; its own time is shown too).
"""

from __future__ import annotations

import argparse
import time

from benchmark.episodes import POSITION_SCALE, EpisodeSource
from benchmark.harness import make_localizer
from benchmark.metrics import aggregate, score_batch
from benchmark.pipeline import batch_plan
from benchmark.results import dumps


def parts(data: str, model: str) -> None:
    t = time.perf_counter()
    src = EpisodeSource(data)
    t_open = time.perf_counter() - t
    t = time.perf_counter()
    specs = src.specs()
    t_specs = time.perf_counter() - t
    groups = batch_plan(specs, 16)
    t = time.perf_counter()
    loaded = [(src.batch(g), src.poses(g)) for g in groups]
    t_load = time.perf_counter() - t
    loc = make_localizer(model)
    t = time.perf_counter()
    beliefs = [loc.localize(b) for b, _ in loaded]  # type: ignore[attr-defined]
    t_model = time.perf_counter() - t
    t = time.perf_counter()
    for bel, (b, _) in zip(beliefs, loaded, strict=True):
        bel.validate(b.size)
    t_check = time.perf_counter() - t
    t = time.perf_counter()
    recs = []
    for bel, (_, poses) in zip(beliefs, loaded, strict=True):
        recs += score_batch(bel, poses[:, -1], poses[:, :-1], POSITION_SCALE)
    t_score = time.perf_counter() - t
    t = time.perf_counter()
    "".join(dumps(r) + "\n" for r in recs)
    t_json = time.perf_counter() - t
    t = time.perf_counter()
    ks = [s.k for g in groups for s in g]  # the records' context sizes, in order
    for k in sorted(set(ks)):
        aggregate([r for r, rk in zip(recs, ks, strict=True) if rk == k])
    t_agg = time.perf_counter() - t
    print(f"{len(specs)} episodes; {model} itself: {t_model:.3f} s")
    for name, v in (("open the split", t_open), ("draw the episodes", t_specs), ("load batches", t_load),
                    ("check beliefs", t_check), ("score", t_score), ("records as JSON", t_json),
                    ("aggregate with CIs", t_agg)):
        print(f"  {name:20s} {v:.3f} s  ({1e3 * v / len(specs):.3f} ms/episode)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="context_prior")
    a = ap.parse_args()
    parts(a.data, a.model)


if __name__ == "__main__":
    main()
