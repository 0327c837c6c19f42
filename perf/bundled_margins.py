"""How far each bundled checkpoint and its preset's seeded initial weights stand from `uniform` on the tiny
split that tests/baselines/test_gqn_bundled.py generates (7 test scenes of 30 frames at 64 x 64; coarse
search; k = 5, 10, 20): the margins that test's BEATS_UNIFORM is set from.

    .venv/bin/python perf/bundled_margins.py --models gen gen_att --out /tmp/margins
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from baselines.gqn import bundled, checkpoint
from baselines.gqn.models import build
from baselines.gqn.presets import SHIPPED
from baselines.gqn.presets import preset as sizes_of
from benchmark.harness import BenchConfig, run
from benchmark.results import Results
from walker.config import GenConfig
from walker.generate import generate
from walker.presets import preset

METRICS = ("xy_logp", "yaw_logp", "xy_mse", "yaw_mse_rad2")


def split(out: Path) -> Path:
    """The test's split, generated once under ``out``."""
    data = out / "data"
    if not data.exists():
        cfg = preset("paper", scenes=8, size=64, shard_size=8, test_fraction=0.875, policy={"frames": 30})
        generate(GenConfig.from_dict(cfg), data, workers=1)
    return data


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", nargs="+", default=["disc", "disc_att", "gen", "gen_att"])
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    data = split(a.out)
    kw = {"contexts": (5, 10, 20), "figures": 0, "search": "coarse"}
    rows = {"uniform": Results.load(run(BenchConfig("uniform", data, a.out / "res" / "uniform", **kw))).per_context}
    for model in a.models:
        ck = bundled.bundled_checkpoint(model, SHIPPED[model])
        if ck is None:
            print(f"{model}: no bundled checkpoint")
            continue
        torch.manual_seed(0)  # the plugin's seeded initial weights (config seed 0)
        init = a.out / f"{model}-init.pt"
        checkpoint.save(init, build(model, sizes_of(SHIPPED[model])).state_dict(), checkpoint.load(ck)["config"], 0)
        for name, c in ((model, None), (f"{model}-init", init)):
            rows[name] = Results.load(run(BenchConfig(model, data, a.out / "res" / name, checkpoint=c, **kw))).per_context
    for name, pc in rows.items():
        print(name, json.dumps({k: {m: round(pc[k][m]["value"], 3) for m in METRICS} for k in pc}), flush=True)


if __name__ == "__main__":
    main()
