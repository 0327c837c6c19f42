"""Why the harness keeps its own work out of the plugin's process: the same ``context_prior`` work timed
alone and beside the harness's kinds of work, in a thread of the same process or in another process.

    .venv/bin/python perf/harness_contention.py --data data/bench1000

Rows (seconds for the same batches, ``--repeat`` rounds, the minimum last):
- ``alone``: the plugin in the main thread, nothing beside it;
- ``thread-load`` / ``process-load``: beside a thread / a process that loads batches without pause;
- ``thread-score`` / ``process-score``: beside a thread / a process that scores beliefs without pause;
- ``thread-python``: beside a thread running plain Python (the interpreter lock's worst case);
- ``handoff``: the plugin in a second thread, handed one batch at a time while the main thread waits.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import threading
import time
from queue import Queue
from typing import Any

from plugin_work import context_prior_work

from benchmark.episodes import POSITION_SCALE, EpisodeSource
from benchmark.harness import make_localizer
from benchmark.metrics import score_batch
from benchmark.pipeline import batch_plan


def _load(stop: Any, data: str) -> None:
    src = EpisodeSource(data)
    parts, i = batch_plan(src.specs(), 16), 0
    while not stop.is_set():
        src.batch(parts[i % len(parts)])
        i += 1


def _score(stop: Any, data: str) -> None:
    src = EpisodeSource(data)
    loc = make_localizer("uniform")
    held = [(loc.localize(src.batch(p)), src.poses(p)) for p in batch_plan(src.specs(), 16)[:8]]  # type: ignore[attr-defined]
    i = 0
    while not stop.is_set():
        b, p = held[i % len(held)]
        score_batch(b, p[:, -1], p[:, :-1], POSITION_SCALE)
        i += 1


def _python(stop: Any, data: str) -> None:
    while not stop.is_set():
        sum(range(1000))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    work, batches = context_prior_work(a.data, 3)
    loc = make_localizer("context_prior")

    inbox: Queue = Queue()
    outbox: Queue = Queue()

    def handed() -> None:
        while (b := inbox.get()) is not None:
            loc.localize(b)  # type: ignore[attr-defined]
            outbox.put(None)

    threading.Thread(target=handed, daemon=True).start()

    def handoff() -> float:
        t = time.perf_counter()
        for b in batches:
            inbox.put(b)
            outbox.get()
        return time.perf_counter() - t

    rows = [("alone", None, None), ("thread-load", threading.Thread, _load), ("process-load", "fork", _load),
            ("thread-score", threading.Thread, _score), ("process-score", "fork", _score),
            ("thread-python", threading.Thread, _python), ("handoff", None, None)]
    work()
    times: dict[str, list[float]] = {r[0]: [] for r in rows}
    for _ in range(a.repeat):
        for name, kind, fn in rows:
            if name == "handoff":
                times[name].append(handoff())
                continue
            stop = mp.get_context("fork").Event() if kind == "fork" else threading.Event()
            side = None
            if kind == "fork":
                side = mp.get_context("fork").Process(target=fn, args=(stop, a.data), daemon=True)
            elif kind is not None:
                side = threading.Thread(target=fn, args=(stop, a.data), daemon=True)
            if side is not None:
                side.start()
                time.sleep(1.0)  # let it get going
            times[name].append(work())
            if side is not None:
                stop.set()
                side.join()
    inbox.put(None)
    print("| beside the plugin | seconds per round | min | min / alone |")
    print("|---|---|---|---|")
    base = min(times["alone"])
    for name, v in times.items():
        print(f"| {name} | {', '.join(f'{x:.2f}' for x in v)} | {min(v):.2f} | {min(v) / base:.2f} |")


if __name__ == "__main__":
    main()
