"""Speed of the four GQN localizers per preset: training iteration time, ELBO candidates per second (generative),
episodes per second (discriminative), FLOPs counted by torch.utils.flop_counter, the fraction of this machine's
fp32 and bf16 convolution throughput measured in the same run, and peak memory (each model in its own process).

    .venv/bin/python perf/gqn_speed.py --presets small paper --out perf/results/gqn_speed.json

Training: batch 36 x (20 context + 1 target) at 32 x 32, Adam step included, at ``--precision`` (default auto, as
mcloc-train and the plugins choose it: bf16 autocast with channels_last where the CPU computes bf16 natively,
else fp32). Search: the plugin's own log_likelihood on 2 episodes x ``--candidates`` poses, at the same
precision. The output names the CPU and the precision.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
import resource
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from mcloc.precision import CHOICES as PRECISIONS


def best_time(fn, reps: int, warm: bool = True) -> float:
    """The fastest of ``reps`` timed calls of ``fn`` (after one untimed warm-up call unless ``warm`` is False)."""
    if warm:
        fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def conv_peak() -> dict[str, float]:
    """GFLOP/s of a large 3 x 3 conv (256 x 128 x 32 x 32 -> 128): fp32, and bf16 channels_last."""
    import torch

    x = torch.rand(256, 128, 32, 32)
    c = torch.nn.Conv2d(128, 128, 3, padding=1)
    flops = 2 * 256 * 128 * 128 * 9 * 32 * 32
    out = {}
    with torch.no_grad():
        out["fp32_gflops"] = flops / best_time(lambda: c(x), 3) / 1e9
        xc, cc = x.contiguous(memory_format=torch.channels_last), c.to(memory_format=torch.channels_last)
        with torch.autocast("cpu", torch.bfloat16):
            out["bf16_gflops"] = flops / best_time(lambda: cc(xc), 5) / 1e9
    return out


def candidate_poses(m: int, episodes: int = 2, seed: int = 0) -> np.ndarray:
    """(episodes, m, 5) random candidate poses for a search call: x, y uniform over the grid's [-1, 1], yaw
    uniform, z and pitch 0."""
    rng = np.random.default_rng(seed)
    shape = (episodes, m)
    return np.stack([rng.uniform(-1, 1, shape), rng.uniform(-1, 1, shape), np.zeros(shape),
                     rng.uniform(-180, 180, shape), np.zeros(shape)], -1)


def plugin(model: str, preset: str, precision: str = "auto") -> Any:
    """The benchmark plugin of ``model`` at ``preset`` and ``precision`` (seeded initial weights); its
    ``config["precision"]`` is the resolved one."""
    from baselines.learned import Disc, DiscAtt, Gen, GenAtt

    cls = {"gen": Gen, "gen_att": GenAtt, "disc": Disc, "disc_att": DiscAtt}[model]
    return cls(config={"preset": preset, "precision": precision})


def random_batch(g: Any) -> SimpleNamespace:
    """A training batch of random data drawn from generator ``g``: 36 x (20 context + 1 target) at 32 x 32, with
    the fields :func:`baselines.gqn.train.losses` reads."""
    import torch

    return SimpleNamespace(context_images=torch.rand(36, 20, 3, 32, 32, generator=g),
                           context_poses=torch.randn(36, 20, 7, generator=g),
                           target_image=torch.rand(36, 3, 32, 32, generator=g),
                           target_pose=torch.randn(36, 7, generator=g),
                           target_cells=torch.zeros(36, 4, dtype=torch.long))


def train_step(model: str, preset: str, precision: str = "auto") -> tuple[Any, Callable[[Any], Callable[[], None]]]:
    """The ``preset`` network of ``model`` in training mode, and ``step_of(module)``: a function that runs one
    ``mcloc-train`` step of ``module`` (that network, or a compiled copy of it) on a fixed random batch of 36:
    ``precision`` (auto: as mcloc-train resolves it), the training loss (fixed noise for the generative models),
    Adam."""
    import torch

    from baselines.gqn.models import autocast
    from baselines.gqn.train import losses

    plug = plugin(model, preset, precision)
    net, resolved = plug.net.train(), plug.config["precision"]
    opt = torch.optim.Adam(net.parameters(), 5e-4)
    g = torch.Generator().manual_seed(0)
    b = random_batch(g)
    noise = [torch.randn(36, net.sizes.z_channels, 8, 8, generator=g) for _ in range(net.sizes.layers)] \
        if model.startswith("gen") else False

    def step_of(m: Any) -> Callable[[], None]:
        def run() -> None:
            with autocast("cpu", resolved):
                loss, _ = losses(m, model, b, 0.3, noise)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        return run

    return net, step_of


def per_model(measure: Callable[..., None], presets: list[str], models: list[str],
              *args: Any) -> Iterator[tuple[str, str, dict[str, Any]]]:
    """(preset, model, record) for each preset and model: ``measure(model, preset, *args, queue)`` run in a
    fresh spawned process, which puts its record on the queue."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    for preset in presets:
        for model in models:
            p = ctx.Process(target=measure, args=(model, preset, *args, q))
            p.start()
            rec = q.get()
            p.join()
            yield preset, model, rec


def flops(fn) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        fn()
    return float(fc.get_total_flops())


def measure(model: str, preset: str, candidates: int, threads: int, precision: str, q: mp.Queue) -> None:
    import torch

    from baselines.gqn.models import GENERATIVE, DiscriminativeGQN, autocast
    from benchmark.checker import synthetic_batch

    if threads:
        torch.set_num_threads(threads)
    plug = plugin(model, preset, precision)
    net = plug.net.train()
    params = sum(p.numel() for p in net.parameters())
    opt = torch.optim.Adam(net.parameters(), 5e-4)
    g = torch.Generator().manual_seed(0)
    b = random_batch(g)
    ci, cp, t, tp, cells = b.context_images, b.context_poses, b.target_image, b.target_pose, b.target_cells

    def step() -> None:
        with autocast("cpu", plug.config["precision"]):
            if model in GENERATIVE:
                ll, kl = net(ci, cp, t, tp, 0.3, True, g)
                loss = (kl.sum(1) - ll).mean()
            else:
                loss = DiscriminativeGQN.nll(net(ci, cp, t), cells).sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    rec = {"model": model, "preset": preset, "params": params, "precision": plug.config["precision"]}
    rec["train_iter_s"] = best_time(step, 3)
    rec["train_gflop_per_iter"] = flops(step) / 1e9
    net.eval()
    batch, _ = synthetic_batch(2, 20)
    if model in GENERATIVE:
        poses = candidate_poses(candidates)
        state = plug.encode(batch)
        dt = best_time(lambda: plug.log_likelihood(state, batch, poses), 2)
        rec["candidates_per_s"] = 2 * candidates / dt
        few = poses[:, :64]
        rec["gflop_per_candidate"] = flops(lambda: plug.log_likelihood(state, batch, few)) / (2 * 64) / 1e9
    else:
        big, _ = synthetic_batch(50, 20)
        dt = best_time(lambda: plug.localize(big), 3)
        rec["episodes_per_s"] = 50 / dt
        rec["gflop_per_episode"] = flops(lambda: plug.localize(batch)) / 2 / 1e9
    rec["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    q.put(rec)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--presets", nargs="+", default=["small", "paper"])
    ap.add_argument("--models", nargs="+", default=["gen", "gen_att", "disc", "disc_att"])
    ap.add_argument("--candidates", type=int, default=1024)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--precision", choices=PRECISIONS, default="auto")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    from mcloc.precision import cpu_model, resolve

    print(f"{cpu_model()}: precision {resolve(a.precision)}")
    peak = conv_peak()
    print(f"conv throughput: fp32 {peak['fp32_gflops']:.0f} GFLOP/s, bf16 channels_last {peak['bf16_gflops']:.0f} GFLOP/s")
    rows = []
    for preset, model, rec in per_model(measure, a.presets, a.models, a.candidates, a.threads, a.precision):
        tf = rec["train_gflop_per_iter"] / rec["train_iter_s"]
        rec["train_gflops"] = tf
        rec["train_frac_bf16_peak"] = tf / peak["bf16_gflops"]
        rec["train_frac_fp32_peak"] = tf / peak["fp32_gflops"]
        if "candidates_per_s" in rec:
            sf = rec["candidates_per_s"] * rec["gflop_per_candidate"]
            rec["search_gflops"] = sf
            rec["search_frac_bf16_peak"] = sf / peak["bf16_gflops"]
            rec["search_frac_fp32_peak"] = sf / peak["fp32_gflops"]
        rows.append(rec)
        speed = (f"{rec['candidates_per_s']:.0f} candidates/s ({rec['gflop_per_candidate']:.3f} GFLOP each)"
                 if "candidates_per_s" in rec else
                 f"{rec['episodes_per_s']:.0f} episodes/s ({rec['gflop_per_episode']:.3f} GFLOP each)")
        print(f"{preset:6s} {model:9s} {rec['params'] / 1e6:6.2f}M params  train {rec['train_iter_s']:.3f} s/it "
              f"({rec['train_gflop_per_iter']:.0f} GFLOP, {tf:.0f} GFLOP/s = "
              f"{rec['train_frac_' + rec['precision'] + '_peak']:.0%} of {rec['precision']} peak)  {speed}  "
              f"peak RSS {rec['peak_rss_mb']:.0f} MB", flush=True)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"machine": platform.processor() or platform.machine(), "cpu": cpu_model(),
                                     "precision": resolve(a.precision), "conv": peak, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
