"""Do two runs score their shared episodes alike? Compares the per-episode records of two results files or
partial logs (``results.json`` or ``partial.jsonl``) by episode key: how many are shared, how many are
bit-identical, and the largest difference of each numeric field. Used to check that a resumed run on another
machine scores as the machine that began it did.

    .venv/bin/python perf/same_records.py A B
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from benchmark.results import read_partial_line


def records(path: Path) -> dict[str, dict[str, Any]]:
    """Episode key -> record, from a results.json or a partial.jsonl (whose first line is the header)."""
    text = path.read_text()
    if path.suffix == ".jsonl":
        rows = [read_partial_line(line, n, path) for n, line in enumerate(text.splitlines()[1:], start=2) if line.strip()]
    else:
        rows = json.loads(text)["episodes"]
    return {r["key"]: r for r in rows}


def _numbers(v: Any) -> list[float]:
    if isinstance(v, bool) or v is None:
        return []
    if isinstance(v, int | float):
        return [float(v)]
    if isinstance(v, list):
        return [x for e in v for x in _numbers(e)]
    return []


def compare(a: dict[str, dict[str, Any]], b: dict[str, dict[str, Any]]) -> dict[str, Any]:
    shared = [k for k in a if k in b]
    same = sum(a[k] == b[k] for k in shared)
    worst: dict[str, float] = {}
    for k in shared:
        for f, va in a[k].items():
            na, nb = _numbers(va), _numbers(b[k].get(f))
            if na and len(na) == len(nb):
                d = max(abs(x - y) if math.isfinite(x) and math.isfinite(y) else float(x != y)
                        for x, y in zip(na, nb, strict=True))
                worst[f] = max(worst.get(f, 0.0), d)
    return {"shared": len(shared), "identical": same, "max_abs_diff": {f: d for f, d in worst.items() if d}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    a = p.parse_args()
    print(json.dumps(compare(records(a.a), records(a.b)), indent=1))


if __name__ == "__main__":
    main()
