"""How the refined and coarse grid searches agree with the full search, for a generative plugin on real episodes.

    .venv/bin/python perf/search_modes.py record --model gen --data data/d6000 --episodes 100 \
        --out perf/results/search_modes/gen.npz
    .venv/bin/python perf/search_modes.py compare perf/results/search_modes/gen.npz [more.npz ...]

``record`` scores, for the first ``--episodes`` test scenes per k, every candidate any mode can ask for:
the 10,000 x, y and 360 yaw cell centres and the 625 + 36 block centres (with the conditioning of the run),
once (the x, y table's pairs of a cell's x with a block centre's y are never asked for: NaN), and saves
them after each episode; run again with a larger ``--episodes`` (same ``--out``), it keeps the episodes recorded
and adds the rest. ``compare`` replays each mode through the harness's own search code
(:func:`benchmark.search.search_scores`) with a plugin that looks the recorded scores up, so each mode's
maps are exactly what it would give on that model, and prints per k: the episodes whose ML x, y cell and
yaw cell equal the full search's, the mean and largest |difference| in the truth's log-probability, and
the candidates scored per episode against the full search's. ``compare --temperature`` replays the scores
divided by a likelihood temperature (docs/models.md, section 3), as a plugin with that temperature gives them.
``record --lattice N`` scores only the far-miss diagnostic's lattice (:func:`baselines.gqn.far_misses.lattice`):
such a recording is for ``perf/far_misses.py``, not ``compare``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from baselines.gqn.far_misses import lattice_mask
from benchmark.api import GenerativeLocalizer
from benchmark.episodes import EpisodeBatch, EpisodeSource
from benchmark.grids import YAW, X, Y
from benchmark.search import XY_BLOCK, YAW_BLOCK, SearchStats, conditioning_of, search_scores

MAX_K = 20  # the recordings' context arrays are padded to this many poses


def _axes() -> tuple[np.ndarray, np.ndarray]:
    """Every x value and every yaw value any mode asks for: cell centres, then block centres."""
    nb, ny = X.n // XY_BLOCK, YAW.n // YAW_BLOCK
    xs = np.concatenate([X.centres, X.lo + (np.arange(nb) + 0.5) * XY_BLOCK * X.width])
    yaws = np.concatenate([YAW.centres, YAW.lo + (np.arange(ny) + 0.5) * YAW_BLOCK * YAW.width])
    return xs, yaws


def record(a: argparse.Namespace) -> None:
    from benchmark.harness import make_localizer

    config = json.loads(a.config) if a.config else {}
    if config.setdefault("temperature", 1.0) != 1.0:  # the replays and fits divide by their own temperatures
        raise SystemExit("a recording holds the raw ELBO (temperature 1); leave 'temperature' out of --config")
    loc = make_localizer(a.model, config, "cpu", a.checkpoint)
    if a.validation:  # the run's held-back train scenes, as mcloc-train calibrate draws them; never the test split
        from baselines.gqn.calibrate import validation_specs

        src = EpisodeSource(a.data, split="train")
        n_val = int(loc.trained_on["val_scenes"])  # type: ignore[attr-defined]
        pool = validation_specs(src.n_scenes - n_val, n_val, src.frames, a.episodes)
    else:
        src = EpisodeSource(a.data)
        pool = src.specs((5, 10, 20), 0, a.episodes)
    by_k = [[s for s in pool if s.k == k][a.skip:] for k in (5, 10, 20)]
    specs = [s for trio in zip(*by_k, strict=True) for s in trio]  # k interleaved: a partial recording has all
    xs, yaws = _axes()
    nc = X.n  # the cells' x values come first in xs, then the block centres'
    cells = [np.meshgrid(np.arange(nc), np.arange(nc), indexing="ij"),
             np.meshgrid(np.arange(nc, xs.size), np.arange(nc, xs.size), indexing="ij")]
    ci = np.concatenate([c[0].ravel() for c in cells])  # cell with cell and block with block: never mixed
    cj = np.concatenate([c[1].ravel() for c in cells])
    gx, gy = xs[ci], xs[cj]
    split = "validation" if a.validation else "test"
    out: dict[str, Any] = {"xs": xs, "yaws": yaws, "keys": [], "k": [], "truth": [], "split": split, "context": [],
                           "ml_temperature": json.dumps(getattr(loc, "extra", {}).get("temperature"))}
    xy_all: list[np.ndarray] = []
    yaw_all: list[np.ndarray] = []
    before = 0.0
    if a.out.exists():  # extend an earlier recording of the same model and data: its episodes are kept
        old = np.load(a.out)
        if str(old["model"]) != a.model or str(old["data"]) != str(a.data) or str(old.get("split", "test")) != split:
            raise SystemExit(f"{a.out} records {old['model']} on {old['data']}; use another --out")
        out["keys"], out["k"], out["truth"] = list(old["keys"]), list(old["k"]), list(old["truth"])
        out["context"] = list(old["context"]) if "context" in old else [np.full((MAX_K, 5), np.nan)] * len(old["keys"])
        xy_all, yaw_all = list(old["xy"].reshape(len(old["keys"]), -1)), list(old["yaw"])
        before = float(old["seconds"])
    done = set(out["keys"])
    t0 = time.perf_counter() - before
    for s in specs:
        if s.key() in done:
            continue
        batch = src.batch([s])
        truth = src.poses([s])[:, -1]
        keep = np.ones(ci.size, dtype=bool)
        if a.lattice:   # the far-miss diagnostic's cheap form: the lattice's cells and the truth's, no yaw
            keep = np.zeros(ci.size, dtype=bool)
            keep[:nc * nc] = lattice_mask(truth[0], a.lattice).ravel()
        for which, grid in (("xy", (gx[keep], gy[keep])), ("yaw", (yaws,)))[:1 if a.lattice else 2]:
            cand = np.repeat(truth[:, None, :], grid[0].size, 1)
            if which == "xy":
                cand[0, :, 0], cand[0, :, 1] = grid
                cand[0, :, 3] = truth[0, 3]
            else:
                cand[0, :, 3] = grid[0]
            state = loc.encode(batch)  # type: ignore[attr-defined]
            ll = np.concatenate([loc.log_likelihood(state, batch, cand[:, i:i + 4096])  # type: ignore[attr-defined]
                                 for i in range(0, cand.shape[1], 4096)], axis=1)
            if which == "xy":
                full = np.full((xs.size, xs.size), np.nan)
                full[ci[keep], cj[keep]] = ll[0]
                xy_all.append(full.ravel())
            else:
                yaw_all.append(ll[0])
        if a.lattice:
            yaw_all.append(np.full(yaws.size, np.nan))
        out["keys"].append(s.key())
        out["k"].append(s.k)
        out["truth"].append(truth[0])
        ctx = np.full((MAX_K, 5), np.nan)   # padded to the largest k: the first k rows are the context poses
        ctx[:s.k] = src.poses([s])[0, :-1]
        out["context"].append(ctx)
        print(f"{s.key()}: {time.perf_counter() - t0:.0f} s", flush=True)
        _save(a, out, xy_all, yaw_all, time.perf_counter() - t0)  # after each episode: a stopped run keeps its work


def _save(a: argparse.Namespace, out: dict[str, Any], xy_all: list[np.ndarray], yaw_all: list[np.ndarray],
          seconds: float) -> None:
    xs, yaws = out["xs"], out["yaws"]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_name(a.out.name + ".part.npz")
    np.savez_compressed(tmp, xy=np.array(xy_all).reshape(len(xy_all), xs.size, xs.size), yaw=np.array(yaw_all),
                        xs=xs, yaws=yaws, keys=np.array(out["keys"]), k=np.array(out["k"]),
                        truth=np.array(out["truth"]), model=a.model, data=str(a.data), seconds=seconds,
                        split=out["split"], context=np.array(out["context"]), ml_temperature=out["ml_temperature"])
    tmp.replace(a.out)


class Lookup(GenerativeLocalizer):
    """Scores from the recording: row e of a batch from episode e's tables (``xy``, ``yaw``: lists)."""

    name = "lookup"

    def __init__(self, xy: list[np.ndarray], yaw: list[np.ndarray], truth: np.ndarray, xs: np.ndarray,
                 yaws: np.ndarray):
        super().__init__()
        self.xy, self.yaw, self.truth = xy, yaw, truth
        self.x_at = {round(float(v), 9): i for i, v in enumerate(xs)}
        self.yaw_at = {round(float(v), 9): i for i, v in enumerate(yaws)}

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        out = np.empty(poses.shape[:2])
        for e, p in enumerate(poses):
            if (p[:, :2] == self.truth[e, :2]).all():  # the yaw search (its x, y are the truth's; never a cell's)
                out[e] = self.yaw[e][[self.yaw_at[round(float(v), 9)] for v in p[:, 3]]]
            else:
                i = [self.x_at[round(float(v), 9)] for v in p[:, 0]]
                j = [self.x_at[round(float(v), 9)] for v in p[:, 1]]
                out[e] = self.xy[e][i, j]
        return out


def temperature_of(arg: str | None, k: int) -> float:
    """``--temperature``: a number, or the JSON of ``mcloc-train calibrate`` (its fit at ``k``); default 1."""
    if arg is None:
        return 1.0
    try:
        return float(arg)
    except ValueError:
        from baselines.gqn.calibrate import temperature_at

        return temperature_at(json.loads(Path(arg).read_text())["temperature"], k)


def ml_temperature_of(arg: str | None, recording: dict[str, Any], k: int) -> float:
    """The ML temperature of the recorded weights at ``k``: ``--ml-temperature`` (as ``temperature_of`` reads it)
    if given, else the one the weights carried when recorded (a bundle's calibration)."""
    if arg is not None:
        return temperature_of(arg, k)
    t = recording.get("ml_temperature")
    if t is None:
        raise SystemExit("the recording carries no ML temperature (its weights had none, or it was made before "
                         "recordings stored it): pass --ml-temperature, e.g. the run's calibration.json")
    from baselines.gqn.calibrate import temperature_at

    return temperature_at(t, k) if isinstance(t, dict) else float(t)


def load_recordings(paths: list[Path]) -> dict[str, Any]:
    """Several recordings of one model and dataset as one (an episode recorded twice is kept once)."""
    rs = [np.load(p) for p in dict.fromkeys(p.resolve() for p in paths)]
    if len({(str(r["model"]), str(r["data"])) for r in rs}) > 1:
        raise SystemExit("the recordings are of different models or datasets")
    seen: set[str] = set()
    fields = ("xy", "yaw", "keys", "k", "truth") + (("context",) if all("context" in r for r in rs) else ())
    out: dict[str, Any] = {k: [] for k in fields}
    for r in rs:
        for e, key in enumerate(r["keys"]):
            if str(key) not in seen:
                seen.add(str(key))
                for k in out:
                    out[k].append(r[k][e])
    if len({str(r["split"]) if "split" in r else "test" for r in rs}) > 1:
        raise SystemExit("the recordings are of different splits")
    carried = {str(r["ml_temperature"]) if "ml_temperature" in r else "null" for r in rs}
    out["ml_temperature"] = json.loads(carried.pop()) if len(carried) == 1 else None
    out.update(model=rs[0]["model"], data=rs[0]["data"], xs=rs[0]["xs"], yaws=rs[0]["yaws"],
               seconds=sum(float(r["seconds"]) for r in rs), split=str(rs[0]["split"]) if "split" in rs[0] else "test")
    return out


def compare(a: argparse.Namespace) -> None:
    r = load_recordings(a.recording)
    n = len(r["keys"])
    rows: dict[str, dict[str, list[float]]] = {}
    ks = np.array(r["k"])
    groups = [g[i:i + a.batch] for k in (5, 10, 20) for g in [np.flatnonzero(ks == k)] for i in range(0, g.size, a.batch)]
    for g in groups:
        k = int(ks[g[0]])
        t = temperature_of(a.temperature, k)
        truth = np.array([r["truth"][e] for e in g])
        loc = Lookup([r["xy"][e] / t for e in g], [r["yaw"][e] / t for e in g], truth, r["xs"], r["yaws"])
        img = np.zeros((len(g), 1, 3, 2, 2), np.float32)
        batch = EpisodeBatch.of(img, np.zeros((len(g), 1, 5)), img[:, 0], [f"e{e}" for e in g])
        maps = {}
        for mode in ("full", "refined", "coarse"):
            st = SearchStats()
            b = search_scores(loc, batch, conditioning_of(truth), mode, stats=st).belief()
            maps[mode] = (b, st.candidates)
        f = maps["full"][0]
        for i in range(len(g)):
            ti, tj, ty = int(X.index(truth[i, 0])), int(Y.index(truth[i, 1])), int(YAW.index(truth[i, 3]))
            for mode in ("refined", "coarse"):
                b, cand = maps[mode]
                row = rows.setdefault(f"{mode} k={k}", {"xy": [], "yaw": [], "dxy": [], "dyaw": [], "c": []})
                row["xy"].append(float(b.xy[i].argmax() == f.xy[i].argmax()))
                row["yaw"].append(float(b.yaw[i].argmax() == f.yaw[i].argmax()))
                row["dxy"].append(abs(float(b.xy[i, ti, tj] - f.xy[i, ti, tj])))
                row["dyaw"].append(abs(float(b.yaw[i, ty] - f.yaw[i, ty])))
                row["c"].append(cand / maps["full"][1])  # the batch's: its padding counts
    print(f"{r['model']} on {r['data']}: {n} episodes, recorded in {float(r['seconds']):.0f} s"
          + (f"; replayed {a.batch} episodes per batch" if a.batch > 1 else ""))
    print("| mode, k | episodes | same x, y cell | same yaw cell | truth xy logp diff mean / max "
          "| truth yaw logp diff mean / max | candidates / full |")
    print("|---|---|---|---|---|---|---|")
    for name, row in rows.items():
        print(f"| {name} | {len(row['xy'])} | {np.mean(row['xy']):.1%} | {np.mean(row['yaw']):.1%} | "
              f"{np.mean(row['dxy']):.4f} / {np.max(row['dxy']):.4f} | {np.mean(row['dyaw']):.4f} / "
              f"{np.max(row['dyaw']):.4f} | {np.mean(row['c']):.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("--model", required=True)
    rec.add_argument("--data", type=Path, required=True)
    rec.add_argument("--episodes", type=int, default=100)
    rec.add_argument("--skip", type=int, default=0, help="leave out the first N of them per k (recorded elsewhere)")
    rec.add_argument("--config", default=None)
    rec.add_argument("--validation", action="store_true",
                     help="the model's validation scenes (the last val_scenes of the train split) instead of test scenes")
    rec.add_argument("--checkpoint", default=None)
    rec.add_argument("--lattice", type=int, default=0,
                     help="score only every N-th x, y cell and the truth's, and no yaw (perf/far_misses.py's cheap form)")
    rec.add_argument("--out", type=Path, required=True)
    cmp = sub.add_parser("compare")
    cmp.add_argument("recording", type=Path, nargs="+", help="recordings of one model, their episodes together")
    cmp.add_argument("--batch", type=int, default=1, help="episodes per search call (of one k, in recorded order)")
    cmp.add_argument("--temperature", default=None,
                     help="replay the scores divided by this temperature (a number, or a calibrate JSON); "
                          "recordings hold the raw ELBO")
    a = ap.parse_args()
    record(a) if a.cmd == "record" else compare(a)


if __name__ == "__main__":
    main()
