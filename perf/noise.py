"""How much this machine's speed varies on identical work: the floor under any overhead measurement.

    .venv/bin/python perf/noise.py --data data/bench1000 --repeat 12

Runs ``context_prior`` on the same 31 batches (every sixth batch of the full protocol, loaded once)
``--repeat`` times in a row, alternately in the main thread and in a second thread (as the harness runs a
plugin), and prints each kind's times and their spread. Nothing else should run meanwhile.
"""

from __future__ import annotations

import argparse
import statistics
import threading

from plugin_work import context_prior_work


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--repeat", type=int, default=12)
    a = ap.parse_args()
    timed, _ = context_prior_work(a.data, 6)

    def work(out: list[float]) -> None:
        out.append(timed())

    times: dict[str, list[float]] = {"main thread": [], "second thread": []}
    for _ in range(a.repeat):
        work(times["main thread"])
        th = threading.Thread(target=work, args=(times["second thread"],))
        th.start()
        th.join()
    for kind, ts in times.items():
        lo, med, hi = min(ts), statistics.median(ts), max(ts)
        print(f"{kind:13s} min {lo:.3f} s  median {med:.3f} s  max {hi:.3f} s  (max/min {hi / lo:.2f}; "
              f"median/min {med / lo:.2f})  all: {', '.join(f'{t:.2f}' for t in ts)}")


if __name__ == "__main__":
    main()
