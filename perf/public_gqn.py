"""ELBO candidates per second of a public PyTorch GQN's generator against the `paper` `gen` plugin, in one run.

The public implementation is wohlert/generative-query-network-pytorch (MIT); it is not part of this project.
Point ``--repo`` at a checkout of it (any folder holding its ``gqn/generator.py``):

    git clone https://github.com/wohlert/generative-query-network-pytorch /tmp/wohlert
    .venv/bin/python perf/public_gqn.py --repo /tmp/wohlert

Its generator is built at the appendix's sizes: 8 layers, 128 hidden channels, 32 x 32 images, an 8 x 8 x 64
representation, 64 latent channels (6.6 GFLOP per candidate, as torch.utils.flop_counter counts it; its canvas
is upsampled to 32 x 32 x 128 at every layer). Its representation network assumes 64 x 64 images, so the
representation it is given is a random 8 x 8 x 64 tensor: a candidate's cost is the generator's alone, as in
our search, where the representation is computed once per episode. A candidate is one row of its
``GeneratorNetwork.forward`` (the target image at one query pose; reconstruction and KL), in chunks of
``--chunk`` rows, as it runs (fp32) and with this machine's bf16 levers applied to it (autocast,
channels_last). Ours: the plugin's ``log_likelihood``, eager and with ``{"compile": true}``, on 2 episodes of
``--candidates`` poses. Rates are the best of ``--repeat`` calls, the settings alternated.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch


def theirs(repo: Path, chunk: int, bf16: bool) -> tuple[Callable[[], None], float]:
    """One call scoring ``chunk`` candidates with the public generator, and its GFLOP per candidate."""
    sys.path.insert(0, str(repo))
    from gqn.generator import GeneratorNetwork  # type: ignore[import-not-found]
    from gqn_speed import flops

    torch.manual_seed(0)
    gen = GeneratorNetwork(x_dim=3, v_dim=7, r_dim=64, z_dim=64, h_dim=128, L=8).eval()
    x, v, r = torch.rand(chunk, 3, 32, 32), torch.randn(chunk, 7), torch.randn(chunk, 64, 8, 8)
    if bf16:
        gen = gen.to(memory_format=torch.channels_last)
        x, r = (t.contiguous(memory_format=torch.channels_last) for t in (x, r))

    def call() -> None:
        with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=bf16):
            mu, kl = gen(x, v, r)
            ll = torch.distributions.Normal(mu.float(), 0.3).log_prob(x.float()).flatten(1).sum(1)
            (ll - kl.float().flatten(1).sum(1)).numpy()

    with torch.no_grad():  # the same network on 4 rows (no autocast: the count does not depend on it)
        gflop = flops(lambda: gen(x[:4], v[:4], r[:4])) / 4 / 1e9
    return call, gflop


def ours(compiled: bool, candidates: int) -> Callable[[], None]:
    from gqn_speed import candidate_poses

    from baselines.learned import Gen
    from benchmark.checker import synthetic_batch

    batch, _ = synthetic_batch(2, 20)
    poses = candidate_poses(candidates)
    plug = Gen(config={"preset": "paper", "compile": compiled})
    state = plug.encode(batch)
    return lambda: plug.log_likelihood(state, batch, poses)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repo", type=Path, required=True, help="a checkout of wohlert/generative-query-network-pytorch")
    ap.add_argument("--chunk", type=int, default=128, help="candidates per call of the public generator")
    ap.add_argument("--candidates", type=int, default=512, help="per episode, 2 episodes per call of ours")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    if not (a.repo / "gqn" / "generator.py").is_file():
        sys.exit(f"error: {a.repo} holds no gqn/generator.py (a checkout of generative-query-network-pytorch)")
    pub32, gflop = theirs(a.repo, a.chunk, False)
    pub16, _ = theirs(a.repo, a.chunk, True)
    settings = {"public fp32": (pub32, a.chunk), "public bf16": (pub16, a.chunk),
                "ours eager": (ours(False, a.candidates), 2 * a.candidates),
                "ours compiled": (ours(True, a.candidates), 2 * a.candidates)}
    for fn, _ in settings.values():
        fn()  # warm (ours compiled: compiles its shape)
    best = dict.fromkeys(settings, 0.0)
    for r in range(a.repeat):
        for name in (list(settings) if r % 2 == 0 else list(settings)[::-1]):
            fn, n = settings[name]
            t = time.perf_counter()
            fn()
            best[name] = max(best[name], n / (time.perf_counter() - t))
    print(f"public generator: {gflop:.2f} GFLOP per candidate; torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")
    print("| setting | candidates/s | against public fp32 |")
    print("|---|---|---|")
    for name, rate in best.items():
        print(f"| {name} | {rate:.1f} | {rate / best['public fp32']:.2f}x |")


if __name__ == "__main__":
    main()
