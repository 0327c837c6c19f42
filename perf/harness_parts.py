"""Where the benchmark harness's own time goes, part by part, one thread, on the full protocol.

    .venv/bin/python perf/harness_parts.py --data data/bench1000
    .venv/bin/python perf/harness_parts.py --data data/bench1000 --candidates-ab 2

Prints the seconds per run of each part the harness does around a plugin (opening the split, drawing the
episodes, loading batches, checking beliefs, scoring, encoding the records as JSON, aggregating with
bootstrap CIs), for the beliefs of ``--model`` (default ``context_prior``; its own time is shown too).
``--candidates-ab N``: N alternated pairs of whole ``nearest_view`` full-search runs with the candidates
built ahead in the loader thread (what the harness does) and built in the main thread, against the model alone.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from bench import _bare, _batches_of, _parts, _replay, _run  # noqa: E402

import benchmark.harness as harness  # noqa: E402
from benchmark.episodes import EpisodeSource  # noqa: E402
from benchmark.harness import COMPACT, make_localizer  # noqa: E402
from benchmark.metrics import aggregate, score_batch  # noqa: E402


def parts(data: str, model: str) -> None:
    t = time.perf_counter()
    src = EpisodeSource(data)
    t_open = time.perf_counter() - t
    t = time.perf_counter()
    specs = src.specs()
    t_specs = time.perf_counter() - t
    groups = _batches_of(specs, 16)
    t = time.perf_counter()
    loaded = [src.load(g) for g in groups]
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
    for bel, (b, truth) in zip(beliefs, loaded, strict=True):
        recs += score_batch(bel, truth, b.context_poses, src.data.position_scale)
    t_score = time.perf_counter() - t
    t = time.perf_counter()
    "".join(json.dumps(r, separators=COMPACT) + "\n" for r in recs)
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


def candidates_ab(data: str, pairs: int) -> None:
    src, groups = _parts(data, 16, None)
    calls = _replay("nearest_view", "full", src, groups)
    _run("uniform", "full", data, None)
    real = harness.full_candidates
    for i in range(pairs):
        for where in (("loader", "main") if i % 2 == 0 else ("main", "loader")):
            if where == "main":  # the loader hands over none: the search builds them in the main thread
                harness.full_candidates = lambda truth: None  # type: ignore[assignment,return-value]
            wall, _ = _run("nearest_view", "full", data, None)
            harness.full_candidates = real
            print(f"candidates built in the {where} thread: run {wall:.2f} s", flush=True)
        print(f"model alone: {_bare('nearest_view', src, groups, calls):.2f} s", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="context_prior")
    ap.add_argument("--candidates-ab", type=int, default=0)
    a = ap.parse_args()
    parts(a.data, a.model)
    if a.candidates_ab:
        candidates_ab(a.data, a.candidates_ab)


if __name__ == "__main__":
    main()
