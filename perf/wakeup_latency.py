"""How long a message takes to reach a sleeping process and come back: the floor under each request the
benchmark's plugin side makes of its worker (a generative search's conditioning, two per batch).

    .venv/bin/python perf/wakeup_latency.py

A forked child echoes small pickled messages over a ``multiprocessing`` pipe. Between round trips the parent
spins on its own core for a gap (0 to 50 ms), as a plugin computes between requests; the child sleeps in
``recv`` meanwhile. On a virtual machine an idle virtual CPU is halted, so the longer the gap, the longer
the child takes to wake. Prints the median and mean round trip per gap (``--trips`` each).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from typing import Any


def _echo(conn: Any) -> None:
    while (msg := conn.recv()) is not None:
        conn.send(msg)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trips", type=int, default=60)
    a = ap.parse_args()
    ours, theirs = mp.Pipe()
    child = mp.get_context("fork").Process(target=_echo, args=(theirs,), daemon=True)
    child.start()
    print("| gap between round trips | median round trip | mean |")
    print("|---|---|---|")
    for gap in (0.0, 0.001, 0.01, 0.05):
        ts = []
        for i in range(a.trips):
            until = time.perf_counter() + gap
            while time.perf_counter() < until:
                pass
            t = time.perf_counter()
            ours.send(("cond", i))
            ours.recv()
            ts.append(time.perf_counter() - t)
        ts.sort()
        print(f"| {gap * 1e3:g} ms | {ts[len(ts) // 2] * 1e6:.0f} us | {sum(ts) / len(ts) * 1e6:.0f} us |", flush=True)
    ours.send(None)
    child.join()


if __name__ == "__main__":
    main()
