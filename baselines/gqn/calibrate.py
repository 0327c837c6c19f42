"""The likelihood temperature of a generative localizer, fitted on validation scenes (docs/models.md, section 3).

A generative plugin's maps are the softmax of its ELBO over the candidates. With sigma = 0.3 over 3072 pixels
the ELBO separates candidates by tens of nats, so the maps are sharp and, where the model misses, the truth's
log-probability falls far below `uniform`'s. Dividing the ELBO by a temperature T (a tempered likelihood,
p(target | pose)^(1/T)) leaves every map's most likely cell where it is and changes only how sharp the maps are.

:func:`calibrate` runs the coarse search of the benchmark (``mode="coarse"``) on protocol episodes built from
the run's validation scenes (the last ``val_scenes`` scenes of the train split, which training never trained
on; the test split is never read) with T = 1, keeps the scores, and picks, per context size, the T on
:data:`TEMPERATURES` that maximizes the mean of xy_logp + yaw_logp of the truth over those episodes (the
plugin sees k, and the sharpness that suits 5 images differs from that for 20; between and beyond the fitted
sizes :func:`temperature_at` interpolates). The coarse search refines the
best-scoring blocks, an order that dividing by T does not change, so the maps at every T come from the same
scores exactly: the fitted objective is what the benchmark's coarse search would score on those episodes.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.episodes import DEFAULT_CONTEXTS, POSITION_SCALE, EpisodeSource, EpisodeSpec, episode_specs
from benchmark.metrics import score_batch
from benchmark.search import SearchScores, conditioning_of, search_scores
from mcloc.errors import McLocError
from mcloc.files import read_json
from walker.shards import sha256

from ..learned import Gen, GenAtt
from ..per_k import at_k

TEMPERATURES = 2.0 ** (np.arange(-8, 65) / 8)
"""The temperatures tried: 1/2 to 256 in steps of 2^(1/8) (9% apart)."""
SEED = 1
"""Seed of the validation episodes' frames (the protocol's test episodes use 0; these are other scenes anyway)."""


class CalibrationError(McLocError, ValueError):
    """The checkpoint is not a generative model's, or the run holds no validation scenes."""


@dataclasses.dataclass
class Scored:
    """One batch of validation episodes: the coarse search's scores at T = 1, the truth and the context poses."""

    scores: SearchScores
    truth: np.ndarray    # (B, 5), the episode frame
    context: np.ndarray  # (B, k, 5)
    k: int


def validation_specs(n_train: int, val_scenes: int, frames: int, episodes: int,
                     contexts: tuple[int, ...] = DEFAULT_CONTEXTS) -> list[EpisodeSpec]:
    """Protocol episodes (as :func:`~benchmark.episodes.episode_specs` draws them) on train-split scenes
    ``n_train`` to ``n_train + val_scenes - 1``: the first ``episodes`` of them per context size."""
    specs = episode_specs(val_scenes, frames, contexts, SEED, episodes)
    return [dataclasses.replace(s, scene=s.scene + n_train) for s in specs]


def tempered(scores: SearchScores, t: float) -> SearchScores:
    """The scores a plugin with temperature ``t`` returns, from those at 1."""
    div = {f: getattr(scores, f) / t for f in ("xy", "yaw", "xy_fine", "yaw_fine") if getattr(scores, f) is not None}
    return dataclasses.replace(scores, **div)


def collect(plugin: Any, source: EpisodeSource, specs: list[EpisodeSpec], batch: int = 16) -> list[Scored]:
    """The coarse search's scores of ``plugin`` (temperature 1) on ``specs``, in batches of one context size."""
    out = []
    for k in sorted({s.k for s in specs}):
        ks = [s for s in specs if s.k == k]
        for i in range(0, len(ks), batch):
            part = ks[i:i + batch]
            poses = source.poses(part)
            truth, context = poses[:, -1], poses[:, :-1]
            scores = search_scores(plugin, source.batch(part), conditioning_of(truth), "coarse")
            scores.check()
            out.append(Scored(scores, truth, context, k))
    return out


def objective(scored: list[Scored], t: float) -> dict[int, dict[str, float]]:
    """Per context size: the mean xy_logp and yaw_logp of the truth at temperature ``t``, and their sum."""
    rows: dict[int, list[tuple[float, float]]] = {}
    for s in scored:
        for r in score_batch(tempered(s.scores, t).belief(), s.truth, s.context, POSITION_SCALE):
            rows.setdefault(s.k, []).append((r["xy_logp_true"], r["yaw_logp_true"]))
    out = {}
    for k, v in sorted(rows.items()):
        m = np.array(v).mean(axis=0)
        out[k] = {"xy_logp": float(m[0]), "yaw_logp": float(m[1]), "sum": float(m.sum()), "episodes": len(v)}
    return out


def fit(scored: list[Scored], temperatures: np.ndarray = TEMPERATURES) -> dict[str, Any]:
    """Per context size, the temperature of ``temperatures`` with the highest mean xy_logp + yaw_logp (the
    smallest of any tie), with the objective there, at 1, and along the whole list."""
    curve = [objective(scored, float(t)) for t in temperatures]
    at_one = objective(scored, 1.0)
    fitted, per_k = {}, {}
    for k in curve[0]:
        best = int(np.argmax([c[k]["sum"] for c in curve]))  # argmax takes the first of equal values
        fitted[str(k)] = float(temperatures[best])
        per_k[str(k)] = {"at_fit": curve[best][k], "at_1": at_one[k],
                         "curve": [[float(t), c[k]["xy_logp"], c[k]["yaw_logp"]]
                                   for t, c in zip(temperatures, curve, strict=True)]}
    return {"temperature": fitted, "per_k": per_k}


def temperature_at(fitted: dict[str, float], k: int) -> float:
    """The temperature for ``k`` context images (:func:`baselines.per_k.at_k`)."""
    return at_k(fitted, k)


def calibrate(checkpoint: Path, data: Path | None = None, episodes: int = 30,
              contexts: tuple[int, ...] = DEFAULT_CONTEXTS, precision: str = "auto", batch: int = 16,
              device: str = "cpu") -> dict[str, Any]:
    """Fit the temperature of the generative checkpoint ``checkpoint`` on its run's validation scenes of
    ``data`` (default: the dataset the run trained on); the JSON-ready result names what it used."""
    from . import checkpoint as ck  # imports torch: not at start-up (tests/test_startup.py)

    blob = ck.load(checkpoint)
    cfg = blob["config"]
    if cfg.get("model") not in ("gen", "gen_att"):
        raise CalibrationError(f"{checkpoint} holds a {cfg.get('model')!r} model: only the generative models "
                               "(gen, gen_att) have a likelihood to temper")
    data = Path(data if data is not None else cfg["data"])
    source = EpisodeSource(data, split="train")
    val = int(cfg.get("val_scenes", 0))
    if val < 1:
        raise CalibrationError(f"the run of {checkpoint} held back no validation scenes (--val-scenes 0): "
                               "there is nothing it did not train on to calibrate with")
    if cfg.get("fingerprint") not in (None, source.fingerprint):
        raise CalibrationError(f"{checkpoint} was trained on dataset {cfg['fingerprint']}, and {data} is "
                               f"{source.fingerprint}: its validation scenes are not the run's")
    specs = validation_specs(source.n_scenes - val, val, source.frames, episodes, contexts)
    cls = {"gen": Gen, "gen_att": GenAtt}[cfg["model"]]
    plugin = cls({"preset": cfg["preset"], "precision": precision, "temperature": 1.0}, device)
    plugin.load_checkpoint(Path(checkpoint))
    result = fit(collect(plugin, source, specs, batch))
    return {"model": cfg["model"], "preset": cfg["preset"], "checkpoint": str(checkpoint),
            "checkpoint_sha256": sha256(Path(checkpoint)), "iteration": blob["iteration"],
            "dataset": str(data), "fingerprint": source.fingerprint,
            "validation_scenes": [source.n_scenes - val, source.n_scenes - 1], "episodes_per_k": episodes,
            "contexts": list(contexts), "search": "coarse", "precision": plugin.config["precision"], **result}


def is_calibration(path: Path) -> bool:
    """Whether ``path`` holds what :func:`calibrate` returns, as ``mcloc-train calibrate`` writes it."""
    try:
        d = read_json(path, "calibration")
    except McLocError:
        return False
    return isinstance(d, dict) and {"model", "checkpoint_sha256", "temperature", "per_k"} <= set(d)
