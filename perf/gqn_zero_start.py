"""What taking the first DRAW layer's convolutions of the all-zero initial states as their biases saves
(``Draw.zero_start``, baselines/gqn/nets/draw.py): the same network with the shortcut on and off, alternated in
one process, for ELBO candidates per second (the plugin's ``log_likelihood``) and a training step.

    .venv/bin/python perf/gqn_zero_start.py --presets small paper --repeat 6

Each figure is the fastest of ``--repeat`` calls per setting; the calls alternate between the settings so that
the machine's drift falls on both. FLOPs are counted with torch.utils.flop_counter.
"""

from __future__ import annotations

import argparse
import time

from gqn_speed import candidate_poses, flops, plugin, train_step


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--presets", nargs="+", default=["small", "paper"])
    ap.add_argument("--models", nargs="+", default=["gen", "gen_att"])
    ap.add_argument("--candidates", type=int, default=512, help="per episode, 2 episodes per call")
    ap.add_argument("--repeat", type=int, default=6)
    a = ap.parse_args()
    from benchmark.checker import synthetic_batch

    batch, _ = synthetic_batch(2, 20)
    n = a.candidates
    poses = candidate_poses(n)
    print("| preset | model | GFLOP/candidate off / on | candidates/s off | on | on/off | train s/it off | on | off/on |")
    print("|---|---|---|---|---|---|---|---|---|")
    for preset in a.presets:
        for model in a.models:
            plug = plugin(model, preset)
            state = plug.encode(batch)
            net, step_of = train_step(model, preset)
            step = step_of(net)
            few = poses[:, :32]
            gf, cand, it = {}, {True: [], False: []}, {True: [], False: []}
            for on in (True, False):
                plug.net.draw.zero_start = on
                gf[on] = flops(lambda: plug.log_likelihood(state, batch, few)) / 64 / 1e9  # noqa: B023
                plug.log_likelihood(state, batch, poses)  # warm
                net.draw.zero_start = on
                step()
            for r in range(a.repeat):
                for on in ((True, False) if r % 2 else (False, True)):
                    plug.net.draw.zero_start = net.draw.zero_start = on
                    t = time.perf_counter()
                    plug.log_likelihood(state, batch, poses)
                    cand[on].append(2 * n / (time.perf_counter() - t))
                    t = time.perf_counter()
                    step()
                    it[on].append(time.perf_counter() - t)
            c_on, c_off, i_on, i_off = max(cand[True]), max(cand[False]), min(it[True]), min(it[False])
            print(f"| {preset} | {model} | {gf[False]:.3f} / {gf[True]:.3f} | {c_off:.0f} | {c_on:.0f} | "
                  f"{c_on / c_off:.2f}x | {i_off:.3f} | {i_on:.3f} | {i_off / i_on:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
