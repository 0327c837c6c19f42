"""Copy results.json files without their per-episode records (about 2 MB each on the full test split), so the
aggregates that docs/results.md quotes can be committed and merged again with ``mcloc-bench table``.

    .venv/bin/python perf/strip_results.py results/t1/*/*/results.json --out perf/results/table1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("results", nargs="+", type=Path)
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    for p in a.results:
        d = json.loads(p.read_text())
        d["episodes"] = []
        name = p.parent.parent.name if p.parent.parent.name != p.parent.name else p.parent.name
        dest = a.out / f"{name}.json"
        dest.write_text(json.dumps(d, separators=(",", ":")) + "\n")
        print(dest)


if __name__ == "__main__":
    main()
