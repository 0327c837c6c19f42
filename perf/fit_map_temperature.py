"""Fit the MAP rows' likelihood temperature per context size on validation episodes, never test ones.

    .venv/bin/python perf/fit_map_temperature.py perf/results/far_misses/gen_att_rank10_val.npz \
        --ml-temperature perf/results/training/d6000/gen_att_rank10/calibration.json \
        --out perf/results/map/gen_att_map_temperature.json

The recording (``perf/search_modes.py record --validation``: the raw ELBO of every candidate of the run's held-back
train scenes) is replayed through the coarse search, as ``mcloc-train calibrate`` fits the ML temperature, with
the MAP plugins' pose prior added: for each temperature of :data:`baselines.gqn.calibrate.TEMPERATURES`, the mean
xy_logp + yaw_logp of the truth per k. The fit is the best temperature per k (the smallest of ties); the JSON
also holds the whole curve and, for comparison, the objective at the weights' ML temperature: the one the recording
carries (a bundle's calibration), or ``--ml-temperature`` (needed for recordings older than that field).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from map_offline import replay
from search_modes import load_recordings, ml_temperature_of

from baselines.gqn.calibrate import TEMPERATURES
from baselines.learned import FITTED_PRIOR


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path, nargs="+")
    ap.add_argument("--ml-temperature", default=None,
                    help="a number or a calibration JSON [default: the one the recorded weights carried]")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    r = load_recordings(a.recording)
    if str(r.get("split", "test")) != "validation":
        raise SystemExit("fit on a recording of validation episodes (perf/search_modes.py record --validation)")
    contexts = [c[:k] for c, k in zip(r["context"], r["k"], strict=True)]

    def objective(t_of_k) -> dict[str, dict[str, float]]:
        rows = replay(r, contexts, FITTED_PRIOR, t_of_k, ["coarse"])
        return {n.split("k=")[1]: {"xy_logp": float(np.mean(v["xy_logp"])), "yaw_logp": float(np.mean(v["yaw_logp"])),
                                   "xy_mse": float(np.mean(v["xy_mse"])), "episodes": len(v["xy_logp"])}
                for n, v in rows.items() if n.startswith("MAP")}

    ml = {str(k): ml_temperature_of(a.ml_temperature, r, k) for k in sorted(set(map(int, r["k"])))}
    curve = [objective(lambda k, t=float(t): t) for t in TEMPERATURES]
    fitted, per_k = {}, {}
    for k in curve[0]:
        sums = [c[k]["xy_logp"] + c[k]["yaw_logp"] for c in curve]
        best = int(np.argmax(sums))
        fitted[k] = float(TEMPERATURES[best])
        per_k[k] = {"at_fit": curve[best][k], "curve": [[float(t), c[k]["xy_logp"], c[k]["yaw_logp"]]
                                                        for t, c in zip(TEMPERATURES, curve, strict=True)]}
    at_ml = objective(lambda k: ml[str(k)])
    out = {"temperature": fitted, "per_k": per_k, "at_ml_temperature": at_ml, "ml_temperature": ml,
           "prior": FITTED_PRIOR, "recordings": [str(p) for p in a.recording], "search": "coarse"}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    for k in sorted(fitted, key=int):
        f, m = per_k[k]["at_fit"], at_ml[k]
        print(f"k = {k}: MAP temperature {fitted[k]:.3g}: xy_logp {f['xy_logp']:.3f}, yaw_logp {f['yaw_logp']:.3f} "
              f"(at the ML temperature: {m['xy_logp']:.3f}, {m['yaw_logp']:.3f}; {f['episodes']} episodes)")


if __name__ == "__main__":
    main()
