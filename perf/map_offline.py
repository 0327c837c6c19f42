"""The MAP rows measured offline: a generative model's recorded searches replayed with the pose prior added.

    .venv/bin/python perf/map_offline.py perf/results/search_modes/gen_att_small_match_d6000*.npz \
        --data data/d6000 \
        --temperature perf/results/search_modes/gen_att_small_match_calibration.json

The recordings (``perf/search_modes.py record``) hold a model's raw ELBO at every candidate of every search
mode for test episodes. Each episode is replayed through the harness's own search code
(:func:`benchmark.search.search_scores`) and scored with the benchmark's metrics
(:func:`benchmark.metrics.score_batch`), twice: as recorded divided by the temperature (ML, the paper's
row) and with the prior's log-probability added to each candidate (MAP). The prior (fitted on the train split
by ``perf/fit_pose_prior.py``) and the temperature (fitted for ML on validation scenes) are taken as given:
nothing is fitted on these test episodes. Prints, per k and mode, the means of xy_mse, xy_logp, yaw_logp and
the candidates scored, and with ``--out`` writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from search_modes import Lookup, load_recordings, temperature_of

from baselines.learned import FITTED_PRIOR
from baselines.pose_prior import PosePrior, prior_at
from benchmark.episodes import POSITION_SCALE, EpisodeBatch, EpisodeSource, EpisodeSpec, episode_specs
from benchmark.metrics import score_batch
from benchmark.search import SearchStats, conditioning_of, search_scores


class _WithPrior(Lookup):
    """The recorded scores plus the prior's log-probability of each candidate given the batch's context."""

    def __init__(self, prior: PosePrior, *a: Any) -> None:
        super().__init__(*a)
        self.prior = prior

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        return super().log_likelihood(state, batch, poses) + self.prior.log_prob(batch.context_poses, poses)


def replay(r: dict[str, Any], contexts: list[np.ndarray], table: dict[str, Any] | None,
           temperature: Any, modes: list[str]) -> dict[str, dict[str, list[float]]]:
    """Per "ROW MODE k=K" (ROW: ML, and MAP when ``table`` is given), each episode's metrics: the recording's
    scores divided by ``temperature(k)``, through the harness's search in each of ``modes``."""
    rows: dict[str, dict[str, list[float]]] = {}
    for e, key in enumerate(r["keys"]):
        truth = np.array(r["truth"][e])[None]
        ctx = contexts[e][None]
        k = ctx.shape[1]
        t = temperature(k)
        img = np.zeros((1, k, 3, 2, 2), np.float32)
        batch = EpisodeBatch.of(img, ctx, img[:, 0], [str(key)])
        tables = ([r["xy"][e] / t], [r["yaw"][e] / t], truth, r["xs"], r["yaws"])
        locs = [("ML", Lookup(*tables))] + ([("MAP", _WithPrior(prior_at(table, k), *tables))] if table else [])
        for name, loc in locs:
            for mode in modes:
                st = SearchStats()
                belief = search_scores(loc, batch, conditioning_of(truth), mode, stats=st).belief()
                rec = score_batch(belief, truth, ctx, POSITION_SCALE)[0]
                row = rows.setdefault(f"{name} {mode} k={k}", {m: [] for m in METRICS})
                for m, field in METRICS.items():
                    row[m].append(st.candidates if field is None else rec[field])
    return rows


METRICS = {"xy_mse": "xy_sqerr", "xy_logp": "xy_logp_true", "yaw_logp": "yaw_logp_true",
           "yaw_mse": "yaw_sqerr_rad2", "cand": None, "xy_est": "xy_est", "yaw_est": "yaw_est"}


def agreement(rows: dict[str, dict[str, list[Any]]], name: str, mode: str, k: int) -> dict[str, float]:
    """How ``mode`` agrees with the full search for row ``name`` at ``k``: the share of episodes with the same
    x, y and yaw cells, the mean and largest |difference| of the truth's log-probabilities, the candidates' ratio."""
    a, f = rows[f"{name} {mode} k={k}"], rows[f"{name} full k={k}"]
    dxy = np.abs(np.subtract(a["xy_logp"], f["xy_logp"]))
    dyaw = np.abs(np.subtract(a["yaw_logp"], f["yaw_logp"]))
    return {"same_xy_cell": float(np.mean([x == y for x, y in zip(a["xy_est"], f["xy_est"], strict=True)])),
            "same_yaw_cell": float(np.mean(np.equal(a["yaw_est"], f["yaw_est"]))),
            "xy_logp_diff_mean": float(dxy.mean()), "xy_logp_diff_max": float(dxy.max()),
            "yaw_logp_diff_mean": float(dyaw.mean()), "yaw_logp_diff_max": float(dyaw.max()),
            "candidates_vs_full": float(np.mean(a["cand"]) / np.mean(f["cand"]))}


def test_contexts(r: dict[str, Any], data: Path) -> list[np.ndarray]:
    """The context poses of a recording's test episodes, read from ``data`` (whose truths must match)."""
    src = EpisodeSource(data)
    by_key = {s.key(): s for s in episode_specs(src.n_scenes, src.frames)}
    out = []
    for e, key in enumerate(r["keys"]):
        spec: EpisodeSpec = by_key[str(key)]
        poses = src.poses([spec])
        if not np.allclose(poses[0, -1], r["truth"][e], atol=1e-9):
            raise SystemExit(f"episode {key}: the recording's truth is not {data}'s; another dataset was scored")
        out.append(poses[0, :-1])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path, nargs="+")
    ap.add_argument("--data", type=Path, required=True, help="the dataset the recordings scored (its test split)")
    ap.add_argument("--prior", type=Path, default=None,
                    help="perf/fit_pose_prior.py's JSON [default: the MAP plugins' own table]")
    ap.add_argument("--temperature", default=None, help="a number or a calibrate JSON (default 1), for ML and MAP")
    ap.add_argument("--map-temperature", default=None, help="MAP's own (a number or a JSON with a temperature "
                                                            "table, e.g. perf/fit_map_temperature.py's) [default: --temperature]")
    ap.add_argument("--modes", default="full,coarse,refined")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    r = load_recordings(a.recording)
    table = json.loads(a.prior.read_text())["prior"] if a.prior else FITTED_PRIOR
    contexts = test_contexts(r, a.data)
    modes = a.modes.split(",")
    rows = replay(r, contexts, None, lambda k: temperature_of(a.temperature, k), modes)
    rows |= {n: v for n, v in replay(r, contexts, table, lambda k: temperature_of(a.map_temperature or a.temperature, k),
                                     modes).items() if n.startswith("MAP")}
    out = {name: {m: float(np.mean(v)) for m, v in row.items() if not m.endswith("_est")}
           | {"episodes": len(row["xy_mse"])}
           for name, row in sorted(rows.items(), key=lambda kv: (kv[0].split()[0], int(kv[0].split("k=")[1]),
                                                                  kv[0].split()[1]))}
    print(f"{r['model']} on {a.data}: {len(r['keys'])} recorded test episodes; prior {a.prior or 'the plugins'}; "
          f"temperature {a.temperature or 1}, MAP's {a.map_temperature or a.temperature or 1}")
    print("| row | episodes | xy_mse | xy_logp | yaw_logp | yaw_mse_rad2 | candidates |")
    print("|---|---|---|---|---|---|---|")
    for name, v in out.items():
        print(f"| {name} | {v['episodes']} | {v['xy_mse']:.4f} | {v['xy_logp']:.3f} | {v['yaw_logp']:.3f} | "
              f"{v['yaw_mse']:.3f} | {v['cand']:.0f} |")
    agree = {}
    if "full" in modes:
        print("| row, mode, k | same x, y cell as full | same yaw cell | truth xy logp diff mean / max | "
              "yaw mean / max | candidates / full |")
        print("|---|---|---|---|---|---|")
        for name in ("ML", "MAP"):
            for k in sorted({int(n.split("k=")[1]) for n in rows}):
                for mode in (m for m in modes if m != "full"):
                    g = agree[f"{name} {mode} k={k}"] = agreement(rows, name, mode, k)
                    print(f"| {name} {mode} k={k} | {g['same_xy_cell']:.0%} | {g['same_yaw_cell']:.0%} | "
                          f"{g['xy_logp_diff_mean']:.4f} / {g['xy_logp_diff_max']:.3f} | {g['yaw_logp_diff_mean']:.4f} / "
                          f"{g['yaw_logp_diff_max']:.3f} | {g['candidates_vs_full']:.3f} |")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"rows": out, "agreement": agree, "prior": table, "temperature": a.temperature,
                                     "map_temperature": a.map_temperature,
                                     "recordings": [str(p) for p in a.recording]}, indent=1) + "\n")


if __name__ == "__main__":
    main()
