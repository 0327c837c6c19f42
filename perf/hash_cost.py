"""What the run-time data checks cost (docs/benchmark.md, "Data integrity"): sha256 throughput over a dataset's
shards and its frame caches, as ``walker.checks`` reads them.

    .venv/bin/python perf/hash_cost.py --data data/
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from walker.checks import cache_dir
from walker.shards import sha256


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, required=True)
    a = ap.parse_args()
    for label, files in (("shards", sorted(a.data.glob("*.h5"))), ("caches", sorted(cache_dir().glob("*.npy")))):
        if not files:
            continue
        t, n = time.perf_counter(), 0
        for f in files:
            sha256(f)
            n += f.stat().st_size
        dt = time.perf_counter() - t
        print(f"{label}: {n / 2**30:.3f} GiB in {dt:.2f} s = {n / 2**30 / dt:.2f} GiB/s")


if __name__ == "__main__":
    main()
