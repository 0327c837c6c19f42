"""The pruned MAP search, measured offline: a generative model's recorded searches replayed as the MAP plugins
score them with ``"prune_nats": B`` (:func:`baselines.pose_prior.prune`), against the full MAP search.

    .venv/bin/python perf/map_pruned.py perf/results/far_misses/gen_att_rank10_val.npz --nats 1,2,3,4,6 --modes refined \\
        --ml-temperature perf/results/training/d6000/gen_att_rank10/calibration.json
    .venv/bin/python perf/map_pruned.py perf/results/far_misses/gen_att_rank10_val.npz --nats "5=1;10=2;20=4" \\
        --modes refined,coarse --ml-temperature perf/results/training/d6000/gen_att_rank10/calibration.json \\
        --out perf/results/map/gen_att_map_pruned_lattice_val.json

On test recordings (``perf/search_modes.py record`` without ``--validation``) add ``--data``. The ML temperature
is the one the recorded weights carried (a bundle's calibration, stored in the recording); a recording of weights
without one, or one older than that field, needs ``--ml-temperature`` (the former bundle's: its calibration in
perf/results/search_modes/; the ranked bundle's: perf/results/training/d6000/gen_att_rank10/calibration.json).

A candidate whose x, y prior is more than B nats below its episode's best cell's is not scored by the model:
it takes its stand-in's likelihood (the same pose at the nearest cell of the lattice of every fourth cell). The
replay counts the model's evaluations as a plugin with the stand-ins cached per search would make them, and
compares each mode's maps with the unpruned full MAP search: the share of episodes with the same MAP x, y and
yaw cells, and the truth's log-probability differences. In the yaw search of an episode whose true x, y is
pruned, the recordings hold no likelihood at the stand-in's x, y; the replay takes the true x, y's there and
says how many episodes that is. Choose B on validation recordings, report it on test ones.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from map_offline import METRICS, _WithPrior, test_contexts
from search_modes import Lookup, load_recordings, ml_temperature_of

from baselines.learned import FITTED_PRIOR, GenAttMap, GenMap
from baselines.pose_prior import best_log_xy, prior_at, prune
from benchmark.episodes import POSITION_SCALE, EpisodeBatch
from benchmark.metrics import score_batch
from benchmark.search import SearchStats, conditioning_of, search_scores


class _Pruned(_WithPrior):
    """The recorded scores, pruned as the MAP plugins prune, plus the prior; counts the model's evaluations."""

    def __init__(self, nats: float, *a: Any) -> None:
        super().__init__(*a)
        self.nats, self.evaluated, self.seen = nats, 0, set()
        self.truth_pruned = False

    def encode(self, batch: EpisodeBatch) -> Any:
        self.seen = set()  # the plugin caches stand-ins per search
        return None

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        ctx = batch.context_poses
        keep, stand_in = prune(self.prior, ctx, poses, best_log_xy(self.prior, ctx), self.nats)
        own = super(_WithPrior, self).log_likelihood(state, batch, poses)
        yaw_search = bool((poses[0, :, :2] == self.truth[0, :2]).all())
        if yaw_search:  # no recorded likelihood at the stand-in's x, y: the true x, y's (counted)
            sub = own
            self.truth_pruned = self.truth_pruned or not bool(keep.all())
        else:
            sub = super(_WithPrior, self).log_likelihood(state, batch, stand_in)
        new = {tuple(p) for p in stand_in[~keep].round(9)} - self.seen
        self.seen |= new
        self.evaluated += int(keep.sum()) + len(new)
        return np.where(keep, own, sub) + self.prior.log_prob(ctx, poses)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path, nargs="+")
    ap.add_argument("--data", type=Path, default=None, help="the dataset of test recordings (their contexts)")
    ap.add_argument("--nats", default="8", help="comma-separated B values, or one table per k as 5=3;10=4;20=5")
    ap.add_argument("--modes", default="refined,coarse")
    ap.add_argument("--ml-temperature", default=None,
                    help="a number or a calibration JSON [default: the one the recorded weights carried]")
    ap.add_argument("--map-temperature", type=Path, default=None,
                    help="perf/fit_map_temperature.py's JSON [default: the MAP plugin's own default_config]")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    r = load_recordings(a.recording)
    if r["split"] == "validation":
        contexts = [c[:k] for c, k in zip(r["context"], r["k"], strict=True)]
    elif a.data is None:
        raise SystemExit("--data is needed for test recordings (their context poses)")
    else:
        contexts = test_contexts(r, a.data)
    temperature = (json.loads(a.map_temperature.read_text())["temperature"] if a.map_temperature else
                   (GenAttMap if "gen_att" in str(r["model"]) else GenMap).default_config["temperature"])
    modes = a.modes.split(",")
    rows: dict[str, dict[str, list[float]]] = {}
    ml_cost: dict[int, list[int]] = {}
    for e, key in enumerate(r["keys"]):
        truth = np.array(r["truth"][e])[None]
        ctx = contexts[e][None]
        k = ctx.shape[1]
        t = float(temperature[str(k)])
        img = np.zeros((1, k, 3, 2, 2), np.float32)
        batch = EpisodeBatch.of(img, ctx, img[:, 0], [str(key)])
        tables = ([r["xy"][e] / t], [r["yaw"][e] / t], truth, r["xs"], r["yaws"])
        prior = prior_at(FITTED_PRIOR, k)
        if "=" in a.nats:  # one B per context size
            per_k = dict(item.split("=") for item in a.nats.split(";"))
            plans = [("full", None, "full")] + [(m, float(per_k[str(k)]), m) for m in modes]
        else:
            plans = [("full", None, "full")] + [(m, float(b), m) for m in modes for b in a.nats.split(",")]
        # the ML refined search's candidates, the cost to beat (the bundle's own temperature)
        tml = ml_temperature_of(a.ml_temperature, r, k)
        st = SearchStats()
        search_scores(Lookup([r["xy"][e] / tml], [r["yaw"][e] / tml], truth, r["xs"], r["yaws"]), batch,
                      conditioning_of(truth), "refined", stats=st)
        ml_cost.setdefault(k, []).append(st.candidates)
        for label, nats, mode in plans:
            loc = _WithPrior(prior, *tables) if nats is None else _Pruned(nats, prior, *tables)
            st = SearchStats()
            belief = search_scores(loc, batch, conditioning_of(truth), mode, stats=st).belief()
            rec = score_batch(belief, truth, ctx, POSITION_SCALE)[0]
            name = f"{label} k={k}" if nats is None else f"{label} B={nats:g} k={k}"
            row = rows.setdefault(name, {m: [] for m in [*METRICS, "evaluated", "truth_pruned"]})
            for m, field in METRICS.items():
                row[m].append(st.candidates if field is None else rec[field])
            row["evaluated"].append(st.candidates if nats is None else loc.evaluated)
            row["truth_pruned"].append(0 if nats is None else int(loc.truth_pruned))
    out: dict[str, Any] = {}
    print(f"{r['model']}: {len(r['keys'])} recorded {r['split']} episodes")
    print("| row | same MAP x, y cell as full | same yaw cell | truth xy logp diff mean / max | yaw mean / max | "
          "evaluations (of the ML refined search's) | truth x, y pruned |")
    print("|---|---|---|---|---|---|---|")
    for name in sorted(rows, key=lambda n: (int(n.split("k=")[1]), n)):
        if name.startswith("full"):
            continue
        k = name.split("k=")[1]
        f, p = rows[f"full k={k}"], rows[name]
        dxy = np.abs(np.subtract(p["xy_logp"], f["xy_logp"]))
        dyaw = np.abs(np.subtract(p["yaw_logp"], f["yaw_logp"]))
        g = {"same_xy_cell": float(np.mean([x == y for x, y in zip(p["xy_est"], f["xy_est"], strict=True)])),
             "same_yaw_cell": float(np.mean(np.equal(p["yaw_est"], f["yaw_est"]))),
             "xy_logp_diff_mean": float(dxy.mean()), "xy_logp_diff_max": float(dxy.max()),
             "yaw_logp_diff_mean": float(dyaw.mean()), "yaw_logp_diff_max": float(dyaw.max()),
             "evaluations": float(np.mean(p["evaluated"])),
             "of_ml_refined": float(np.mean(p["evaluated"]) / np.mean(ml_cost[int(k)])),
             "truth_pruned": int(np.sum(p["truth_pruned"])),
             "episodes": len(p["xy_logp"]), "xy_logp": float(np.mean(p["xy_logp"])),
             "yaw_logp": float(np.mean(p["yaw_logp"])), "xy_mse": float(np.mean(p["xy_mse"]))}
        out[name] = g
        print(f"| {name} | {g['same_xy_cell']:.1%} | {g['same_yaw_cell']:.1%} | {g['xy_logp_diff_mean']:.4f} / "
              f"{g['xy_logp_diff_max']:.3f} | {g['yaw_logp_diff_mean']:.4f} / {g['yaw_logp_diff_max']:.3f} | "
              f"{g['evaluations']:.0f} ({g['of_ml_refined']:.2f}) | {g['truth_pruned']} of {g['episodes']} |")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"rows": out, "recordings": [str(p) for p in a.recording],
                                     "temperature": temperature, "prior": FITTED_PRIOR,
                                     "ml_refined_candidates": {str(k): float(np.mean(v)) for k, v in ml_cost.items()}},
                                    indent=1) + "\n")


if __name__ == "__main__":
    main()
