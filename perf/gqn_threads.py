"""Two training runs at a time with one thread each, or one at a time with two threads: which trains more
iterations per second on this machine? Times real ``mcloc-train`` runs (the logged ``wall_s`` between two
iterations, so start-up and the cache build are left out).

    .venv/bin/python perf/gqn_threads.py --data data/d6000 --model disc --iterations 120
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

TRAIN = [sys.executable, "-m", "baselines.gqn.cli"]


def _cmd(model: str, data: str, out: Path, iterations: int, threads: int) -> list[str]:
    return [*TRAIN, "--model", model, "--data", data, "--out", str(out), "--iterations", str(iterations),
            "--threads", str(threads), "--log-every", "10", "--val-every", str(10 * iterations),
            "--checkpoint-every", str(10 * iterations), "--no-progress"]


def _rate(out: Path, skip: int) -> float:
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    a = next(r for r in rows if r["iteration"] >= skip)
    b = rows[-1]
    return (b["iteration"] - a["iteration"]) / (b["wall_s"] - a["wall_s"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default="disc")
    ap.add_argument("--iterations", type=int, default=120)
    a = ap.parse_args()
    skip = a.iterations // 4
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        subprocess.run(_cmd(a.model, a.data, t / "one", a.iterations, 2), check=True, capture_output=True)
        one = _rate(t / "one", skip)
        procs = [subprocess.Popen(_cmd(a.model, a.data, t / f"pair{i}", a.iterations, 1),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(2)]
        for p in procs:
            if p.wait():
                raise SystemExit("a paired run failed")
        pair = sum(_rate(t / f"pair{i}", skip) for i in range(2))
    print(json.dumps({"model": a.model, "one_run_2_threads_it_s": round(one, 3),
                      "two_runs_1_thread_total_it_s": round(pair, 3), "pair_over_one": round(pair / one, 3)}))


if __name__ == "__main__":
    main()
