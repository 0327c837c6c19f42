"""The matching diagnostic (docs/models.md, "matching"): train one of the four models on the copy task (each target
is one of its own context frames) or the near-copy task (a frame 1-3 steps from one), and log every
``--eval-every`` iterations the per-map NLL (generative: reconstruction, KL, and how much and how often the
target's ELBO at its own pose beats the ELBO at another context frame's pose) and, for the attention models and
disc's panorama, the weight on the source frame and the entropy, on fixed batches of held-back train scenes.

    .venv/bin/python perf/copy_task.py --model disc_att --preset small_match --data data/d360 --iterations 1500 --out copy.jsonl
    .venv/bin/python perf/copy_task.py --model disc_att --preset small ...   # the appendix's reader
    .venv/bin/python perf/copy_task.py --model disc --preset small_match ...  # the panorama
    .venv/bin/python perf/copy_task.py --model gen_att --preset small_match --iterations 300 ...

Each line of ``--out`` is one evaluation (JSON); the last line also holds the run's settings and machine.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from baselines.gqn.copy_task import TASKS, evaluate, task_batch, uniform_nll
from baselines.gqn.data import TrainData
from baselines.gqn.models import autocast, build, set_precision
from baselines.gqn.nets.attention import MatchReader
from baselines.gqn.nets.mixture import param_groups
from baselines.gqn.presets import GENERATIVE, MODELS, preset
from baselines.gqn.train import losses
from mcloc.precision import CHOICES, cpu_model, resolve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", choices=MODELS, required=True)
    ap.add_argument("--preset", default="small")
    ap.add_argument("--sizes", default="{}", help="JSON of preset size overrides, e.g. '{\"att_match\": 1}'")
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--task", choices=TASKS, default="copy")
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=36)
    ap.add_argument("--context", type=int, default=20)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--warmup", type=int, default=0, help="linear lr warmup iterations")
    ap.add_argument("--sigma", type=float, default=0.3, help="generative output sigma (fixed)")
    ap.add_argument("--temperature", type=float, default=None,
                    help="initial temperature of the matching reader [default: MATCH_TEMPERATURE]")
    ap.add_argument("--precision", choices=CHOICES, default="auto")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--val-scenes", type=int, default=30)
    ap.add_argument("--eval-every", type=int, default=100)
    ap.add_argument("--eval-batches", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()

    torch.set_num_threads(a.threads)
    precision = resolve(a.precision)
    sizes = replace(preset(a.preset), **{k: int(v) for k, v in json.loads(a.sizes).items()})
    data = TrainData(a.data, val_scenes=a.val_scenes)
    torch.manual_seed(a.seed)
    net = build(a.model, sizes)
    if a.temperature is not None:
        for m in net.modules():
            if isinstance(m, MatchReader):
                m.log_temperature.data.fill_(math.log(a.temperature))
    net = set_precision(net, precision)
    opt = torch.optim.Adam(param_groups(net, a.lr), lr=a.lr)
    base_lr = [g["lr"] for g in opt.param_groups]
    evals = [task_batch(data, a.seed, j, a.batch, a.context, a.task, validation=True) for j in range(a.eval_batches)]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    settings = {**{k: str(v) if isinstance(v, Path) else v for k, v in vars(a).items()}, "sizes": sizes.to_dict(),
                "precision": precision, "cpu": cpu_model(), "torch": torch.__version__, "uniform": uniform_nll()}
    noise = False
    t0 = time.perf_counter()
    with open(a.out, "w") as log:
        for it in range(a.iterations + 1):
            if it % a.eval_every == 0 or it == a.iterations:
                ev = [evaluate(net, a.model, b, s, a.sigma) for b, s in evals]
                rec = {"iteration": it, "wall_s": time.perf_counter() - t0,
                       "nll": {m: float(np.mean([e.nll[m] for e in ev])) for m in ev[0].nll}}
                if ev[0].source_mass is not None:
                    rec["source_mass"] = float(np.mean([e.source_mass for e in ev]))
                    if ev[0].mixture_mass is not None:
                        rec["mixture_mass"] = float(np.mean([e.mixture_mass for e in ev]))
                    rec["layer_mass"] = np.mean([e.layer_mass for e in ev], 0).round(4).tolist()
                    rec["entropy"] = np.mean([e.entropy for e in ev], 0).round(3).tolist()
                    rec["chance"] = ev[0].chance
                if it == a.iterations:
                    rec["settings"] = settings
                log.write(json.dumps(rec) + "\n")
                log.flush()
                print(json.dumps({k: v for k, v in rec.items() if k != "settings"}), flush=True)
            if it == a.iterations:
                break
            for g, lr in zip(opt.param_groups, base_lr, strict=True):
                g["lr"] = lr * min(1.0, (it + 1) / a.warmup) if a.warmup else lr
            b, _ = task_batch(data, a.seed, it, a.batch, a.context, a.task)
            if a.model in GENERATIVE:
                noise = True
            with autocast("cpu", precision):
                loss, _ = losses(net, a.model, b, a.sigma, noise)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()


if __name__ == "__main__":
    main()
