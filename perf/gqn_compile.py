"""ELBO candidates per second of the generative plugins, eager against ``{"compile": true}``, in one process
per model (the compile time is reported too).

    .venv/bin/python perf/gqn_compile.py --presets small paper --out perf/results/gqn_compile.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main() -> None:
    from gqn_speed import best_time, candidate_poses  # perf/ is on the path when this script runs

    from baselines.learned import Gen, GenAtt
    from benchmark.checker import synthetic_batch

    ap = argparse.ArgumentParser()
    ap.add_argument("--presets", nargs="+", default=["small", "paper"])
    ap.add_argument("--candidates", type=int, default=1024)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    batch, _ = synthetic_batch(2, 20)
    m = a.candidates
    poses = candidate_poses(m)
    rows = []
    for preset in a.presets:
        for cls in (Gen, GenAtt):
            rec = {"model": cls.name, "preset": preset}
            for compiled in (False, True):
                plug = cls(config={"preset": preset, "compile": compiled})
                state = plug.encode(batch)
                t0 = time.perf_counter()
                first = plug.log_likelihood(state, batch, poses)
                warm = time.perf_counter() - t0
                dt = best_time(lambda: plug.log_likelihood(state, batch, poses), 2, warm=False)  # noqa: B023
                key = "compiled" if compiled else "eager"
                rec[f"{key}_candidates_per_s"] = 2 * m / dt
                rec[f"{key}_first_call_s"] = warm
                rec[f"{key}_scores"] = first
            rec["max_abs_diff"] = float(np.abs(rec.pop("compiled_scores") - rec.pop("eager_scores")).max())
            rows.append(rec)
            print(f"{preset:6s} {cls.name:8s} eager {rec['eager_candidates_per_s']:.0f}/s, compiled "
                  f"{rec['compiled_candidates_per_s']:.0f}/s (first call {rec['compiled_first_call_s']:.0f} s), "
                  f"max |diff| {rec['max_abs_diff']:.3f} nats", flush=True)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
