"""The paper's four learned localizers as benchmark plugins: ``gen``, ``gen_att`` (generative: the ELBO of the
target image at each candidate pose) and ``disc``, ``disc_att`` (discriminative: the 4 log-probability maps).

Thin adapters over :mod:`baselines.gqn`; torch is imported only when a model is built, so ``mcloc-bench ls``
stays fast. Trained weights come from ``mcloc-train`` (``--checkpoint runs/MODEL/last.pt``) or, without
``--checkpoint``, from the checkpoints shipped for the ``small`` preset (:mod:`baselines.gqn.bundled`). An
instance holds the preset's seeded initial weights until one is loaded: the conformance checker uses those,
and the benchmark refuses to score them (:attr:`requires_checkpoint`).

Generative score: the ELBO with every latent at its posterior mean, log N(target | decoder mean, sigma^2) minus
the KL of the posterior to the prior summed over layers, at the run's final sigma. It is deterministic (a
sampled ELBO would break the checker's determinism rules) and, like the sampled one, a lower bound on
log p(target | pose, context) up to the posterior's entropy; docs/models.md says why. The plugin returns it
divided by a temperature: 1 (the paper's likelihood) unless the checkpoint carries one fitted on validation
scenes (:mod:`baselines.gqn.calibrate`) or the config sets ``temperature``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from benchmark.api import DiscriminativeLocalizer, GenerativeLocalizer, LocalizerError, check_positive
from benchmark.belief import COMPONENTS, PoseBelief
from benchmark.episodes import EpisodeBatch
from mcloc.precision import resolve
from mcloc.values import is_context_size
from walker.labels import to_model_vector

from .gqn.presets import SHIPPED, preset
from .gqn.shipped import bundled_checkpoint
from .per_k import at_k
from .pose_prior import best_log_xy, prior_at, prune

# Candidates per forward pass (the generative plugins' ``rows`` config), chosen per machine unless set.
# fp32 on a CPU: 128 (perf/gqn_rows.py, AMD EPYC, one thread: 1.38-1.55x the candidates/s of 1024 for the
# bundled gen and gen_att, the same scores bit for bit; 64-256 within 10% of it). The bf16 paths (AMX, CUDA)
# keep 1024, where docs/models.md's speeds were measured.
ROWS_FP32_CPU = 128
ROWS_BF16 = 1024

# The MAP rows' pose prior per context size, fitted on data/d6000's train split (perf/fit_pose_prior.py ->
# perf/results/pose_prior.json, rounded to 4 digits); other sizes interpolate (baselines.per_k).
FITTED_PRIOR = {
    "5": {"sigma_xy": 0.1292, "kappa_yaw": 5.818, "floor_xy": 0.06901, "floor_yaw": 0.7126},
    "10": {"sigma_xy": 0.08581, "kappa_yaw": 8.077, "floor_xy": 0.04327, "floor_yaw": 0.5642},
    "20": {"sigma_xy": 0.05144, "kappa_yaw": 8.077, "floor_xy": 0.02713, "floor_yaw": 0.2801},
}


def resolve_rows(rows: object, precision: str, device: str, owner: str) -> int:
    """None or ``auto`` (the default) -> :data:`ROWS_BF16` for bf16 or a CUDA device, else
    :data:`ROWS_FP32_CPU`; an int >= 1 as given. Raises LocalizerError for anything else."""
    if rows is None or rows == "auto":
        return ROWS_BF16 if precision == "bf16" or device.split(":")[0] == "cuda" else ROWS_FP32_CPU
    if isinstance(rows, bool) or not isinstance(rows, int) or rows < 1:
        raise LocalizerError(f"{owner}: config key 'rows' must be 'auto' or an integer >= 1, got {rows!r}")
    return rows


class _Learned:
    """What the four adapters share: the network, its preset, weights, device and precision."""

    devices: ClassVar[tuple[str, ...]] = ("cpu", "cuda")
    requires_checkpoint: ClassVar[bool] = True
    network: ClassVar[str]   # the model whose network and checkpoints it uses (its name, but for the MAP rows)
    config: dict[str, Any]
    device: str

    @classmethod
    def checkpoint_help(cls) -> str:
        return (f"{cls.name} needs trained weights and ships none for this preset: train them with `mcloc-train "
                f"--model {cls.network} --data data/ --out runs/{cls.network}` and pass "
                f"`--checkpoint runs/{cls.network}/last.pt`")

    def default_checkpoint(self) -> Path | None:
        return bundled_checkpoint(self.network, self.config["preset"])

    def checkpoint_fingerprint(self) -> str | None:
        return None if self.trained_on is None else self.trained_on.get("fingerprint")

    def _setup(self) -> None:
        import torch

        from .gqn.models import build, set_precision  # imports torch: not at start-up (tests/test_startup.py)

        try:
            self.sizes = preset(self.config["preset"])
        except ValueError as e:
            raise LocalizerError(f"{self.name}: {e}") from None
        if self.config["precision"] == "fp64":
            raise LocalizerError(f"{self.name}: precision must be auto, bf16 or fp32, got 'fp64'")
        try:  # the run records what auto chose on this machine
            self.config["precision"] = resolve(self.config["precision"], self.device)
        except ValueError as e:
            raise LocalizerError(f"{self.name}: {e}") from None
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(self.config["seed"]))
            self.net = build(self.network, self.sizes)
        self.net = set_precision(self.net.eval().to(self.device), self.config["precision"])
        self.sigma = 0.3
        self.trained_on: dict[str, Any] | None = None

    def load_checkpoint(self, path: Path) -> None:
        from .gqn.checkpoint import CheckpointError, load  # imports torch: not at start-up (tests/test_startup.py)

        try:
            blob = load(path, self.network, self.sizes.to_dict())
        except CheckpointError as e:
            raise LocalizerError(f"{self.name}: {e}") from None
        self.net.load_state_dict(blob["model"])
        self.sigma = float(blob["config"].get("sigma_end", 0.3))
        self.trained_on = blob["config"]
        self.extra: dict[str, Any] = blob["extra"]

    def _autocast(self) -> Any:
        from .gqn.models import autocast  # imports torch: not at start-up (tests/test_startup.py)

        return autocast(self.device, self.config["precision"])

    def _tensor(self, a: np.ndarray) -> Any:
        import torch

        return torch.from_numpy(np.array(a, dtype=np.float32)).to(self.device)

    def _context(self, batch: EpisodeBatch) -> tuple[Any, Any]:
        return self._tensor(batch.context_images), self._tensor(batch.context_poses7())


class _Generative(_Learned, GenerativeLocalizer):
    default_config: ClassVar[dict[str, Any]] = {"preset": "small", "precision": "auto", "seed": 0, "rows": None,
                                                "compile": False, "temperature": None, "score": "elbo",
                                                "samples": 8}
    SCORES = ("elbo", "iwae", "prior")
    """``score``: the posterior-mean ELBO (the default); the importance-weighted bound with ``samples``
    posterior samples, the same standard-normal draws for every candidate (seeded by ``seed``), so a candidate's
    score does not depend on the others of its call; or ``prior``, the decoder's density of the target with the
    latents at their prior means (no posterior; docs/models.md, section 7)."""

    def __init__(self, config: dict[str, Any] | None = None, device: str = "cpu"):
        super().__init__(config, device)
        if self.config["score"] not in self.SCORES:
            raise LocalizerError(f"{self.name}: config key 'score' must be one of {', '.join(self.SCORES)}, got "
                                 f"{self.config['score']!r}")
        n = self.config["samples"]
        if not (isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 1024):
            raise LocalizerError(f"{self.name}: config key 'samples' must be an integer in [1, 1024], got {n!r}")
        if self.config["score"] != "elbo" and self.config["compile"]:
            raise LocalizerError(f"{self.name}: the {self.config['score']} score runs eager only: drop \"compile\"")
        self._noise: list[list[Any]] | None = None  # the iwae score's draws, made on first use
        t = self.config["temperature"]
        if isinstance(t, dict):  # fitted per context size, as a bundle's calibration is
            if not t or not all(is_context_size(k) and isinstance(v, int | float)
                                and not isinstance(v, bool) and 0 < v < float("inf") for k, v in t.items()):
                raise LocalizerError(f"{self.name}: config key 'temperature' as a table must map context sizes "
                                     f"(\"5\") to finite numbers > 0, got {t!r}")
        elif t is not None:
            check_positive(self.config, ("temperature",), self.name)
        self.temperature: float | dict[str, float] = 1.0 if t is None else (dict(t) if isinstance(t, dict) else float(t))
        self._setup()
        # the run records the number chosen, as it records the precision
        self.config["rows"] = resolve_rows(self.config["rows"], self.config["precision"], self.device, self.name)
        self._compiled: Any = None

    def load_checkpoint(self, path: Path) -> None:
        """The weights, and unless the config sets ``temperature``, the one the checkpoint carries (a bundle
        fitted on validation scenes, :mod:`baselines.gqn.calibrate`; 1 otherwise)."""
        super().load_checkpoint(path)
        if self.config["temperature"] is None:
            self.temperature = self.extra.get("temperature", 1.0)

    def _temperature(self, k: int) -> float:
        t = self.temperature
        return float(t) if not isinstance(t, dict) else at_k(t, k)

    def encode(self, batch: EpisodeBatch) -> Any:
        import torch

        ci, cp = self._context(batch)
        target = self._tensor(batch.target_images)
        with torch.no_grad(), self._autocast():
            return {"prepared": self.net.prepare(ci, cp, target), "target": target}

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        import torch

        b, m = poses.shape[:2]
        v = self._tensor(to_model_vector(np.asarray(poses, dtype=np.float64)))      # (B, M, 7)
        rows = self.config["rows"]
        if self.config["compile"]:
            return self._compiled_scores(state, v, rows) / self._temperature(batch.k)
        out = np.empty((b, m), dtype=np.float64)
        per = max(1, rows // m)                     # episodes per chunk when one episode's candidates fit
        step = m if per > 1 or m <= rows else rows  # candidates per chunk otherwise
        noise = self._iwae_noise() if self.config["score"] == "iwae" else None
        with torch.no_grad(), self._autocast():
            for e0 in range(0, b, per):
                e1 = min(b, e0 + per)
                p = state["prepared"].slice(e0, e1)
                t = state["target"][e0:e1]
                for c0 in range(0, m, step):
                    c1 = min(m, c0 + step)
                    q = v[e0:e1, c0:c1].reshape(-1, 7)
                    if self.config["score"] == "prior":
                        score = self.net.prior_loglik(p, q, t, self.sigma, c1 - c0)
                    elif noise is None:
                        ll, kl = self.net.elbo_terms(p, q, t, self.sigma, c1 - c0)
                        score = ll - kl.sum(1)
                    else:  # log (1/K) sum_k p(target, z_k) / q(z_k | target), z_k = the k-th fixed draw
                        terms = []
                        for eps in noise:
                            ratio: list[Any] = []
                            ll, _ = self.net.elbo_terms(p, q, t, self.sigma, c1 - c0, noise=eps, log_ratio=ratio)
                            terms.append(ll + torch.stack(ratio, 1).sum(1))
                        score = torch.logsumexp(torch.stack(terms, 0), 0) - math.log(len(noise))
                    out[e0:e1, c0:c1] = score.double().reshape(e1 - e0, c1 - c0).cpu().numpy()
        return out / self._temperature(batch.k)

    def _iwae_noise(self) -> list[list[Any]]:
        """The iwae score's draws: ``samples`` lists of one standard-normal latent per layer, from ``seed``."""
        import torch

        if self._noise is None:
            g = torch.Generator().manual_seed(int(self.config["seed"]))
            shape = (1, *self.net.latent_shape())
            layers = len(self.net.draw.layers)
            self._noise = [[torch.randn(shape, generator=g).to(self.device) for _ in range(layers)]
                           for _ in range(int(self.config["samples"]))]
        return self._noise


    def _compiled_scores(self, state: Any, v: Any, rows: int) -> np.ndarray:
        """``torch.compile``d scoring (docs/models.md). Each call has a shape from a short list, each compiled
        once: E episodes x P candidates, P the power of two that holds the call's candidates per episode (up
        to ``rows``; more are split into chunks of ``rows``) and E = min(batch, rows // P).
        Candidates are padded by repeating an episode's last one, episodes by repeating the last episode."""
        import torch

        if self._compiled is None:
            self._compiled = torch.compile(self.net.elbo_terms, dynamic=False)
        b, m = v.shape[:2]
        out = np.empty((b, m), dtype=np.float64)
        with torch.no_grad(), self._autocast():
            for c0 in range(0, m, rows):
                c1 = min(m, c0 + rows)
                n = c1 - c0
                pad = min(rows, 1 << (n - 1).bit_length())  # candidates per episode in the call
                per = max(1, min(b, rows // pad))            # episodes per call (no more than the batch has)
                q = v[:, c0:c1]
                if n < pad:
                    q = torch.cat([q, q[:, -1:].expand(b, pad - n, 7)], 1)
                for e0 in range(0, b, per):
                    e1 = min(b, e0 + per)
                    full = e1 - e0 == per  # then views of the episodes, else copies padded with the last
                    idx: slice | list[int] = slice(e0, e1) if full else [*range(e0, e1)] + [e1 - 1] * (per - e1 + e0)
                    ll, kl = self._compiled(state["prepared"].take(idx), q[idx].reshape(-1, 7),
                                            state["target"][idx], self.sigma, pad)
                    scores = (ll - kl.sum(1)).double().reshape(per, pad)[: e1 - e0, :n]
                    out[e0:e1, c0:c1] = scores.cpu().numpy()
        return out


class _Discriminative(_Learned, DiscriminativeLocalizer):
    default_config: ClassVar[dict[str, Any]] = {"preset": "small", "precision": "auto", "seed": 0}

    def __init__(self, config: dict[str, Any] | None = None, device: str = "cpu"):
        super().__init__(config, device)
        self._setup()

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        import torch

        ci, cp = self._context(batch)
        with torch.no_grad(), self._autocast():
            maps = self.net(ci, cp, self._tensor(batch.target_images))
        return PoseBelief(**{c: maps[c].double().cpu().numpy() for c in COMPONENTS})


class _MAP(_Generative):
    """A generative model's maximum a posteriori score: its tempered log-likelihood plus the log-probability of
    the candidate under the pose prior p(pose | context) (:mod:`baselines.pose_prior`, fitted on the train
    split: ``perf/fit_pose_prior.py``). The paper's row is the likelihood alone; this is its own row.

    ``prune_nats`` (a number, a table per context size, or None): the model scores only the candidates whose x, y
    prior is within that many nats of the episode's best cell's; the others take the likelihood of their stand-in,
    the same pose at the nearest cell of a lattice of every fourth cell (:func:`baselines.pose_prior.prune`),
    scored once per search. The bound is measured against the full MAP search (``perf/map_pruned.py``,
    docs/models.md, section 7)."""

    default_config: ClassVar[dict[str, Any]] = {**_Generative.default_config, "prior": FITTED_PRIOR,
                                                "prune_nats": None}

    def __init__(self, config: dict[str, Any] | None = None, device: str = "cpu"):
        super().__init__(config, device)

        try:
            prior_at(self.config["prior"], 1)
        except ValueError as e:
            raise LocalizerError(f"{self.name}: config key 'prior': {e}") from None
        nats = self.config["prune_nats"]
        values = list(nats.values()) if isinstance(nats, dict) else [nats]
        if nats is not None and not all(isinstance(v, int | float) and not isinstance(v, bool) and 0 < v < 1e6
                                        for v in values):
            raise LocalizerError(f"{self.name}: config key 'prune_nats' must be None, a number > 0 or a table of "
                                 f"them per context size, got {nats!r}")
        self._priors: dict[int, Any] = {}   # per context size, read once
        self.evaluated = 0                  # candidates the model scored (pruning's saving: perf/map_pruned.py)

    def _prior(self, k: int) -> Any:
        prior = self._priors.get(k)
        if prior is None:
            prior = self._priors[k] = prior_at(self.config["prior"], k)
        return prior

    def _nats(self, k: int) -> float | None:
        nats = self.config["prune_nats"]
        return None if nats is None else float(at_k(nats, k) if isinstance(nats, dict) else nats)

    def encode(self, batch: EpisodeBatch) -> Any:
        state = super().encode(batch)
        if self._nats(batch.k) is not None:  # each search's own: its best cells and its stand-ins scored
            state = {**state, "best_xy": best_log_xy(self._prior(batch.k), batch.context_poses), "stand_ins": {}}
        return state

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        prior, nats = self._prior(batch.k), self._nats(batch.k)
        log_prior = prior.log_prob(batch.context_poses, poses)
        if nats is None:
            self.evaluated += poses.shape[0] * poses.shape[1]
            return super().log_likelihood(state, batch, poses) + log_prior
        keep, stand_in = prune(prior, batch.context_poses, poses, state["best_xy"], nats)
        known: dict[tuple[int, tuple[float, ...]], float] = state["stand_ins"]
        todo = [[tuple(p) for p in np.asarray(poses[e])[keep[e]]] for e in range(poses.shape[0])]
        for e in range(poses.shape[0]):
            todo[e] += [q for q in dict.fromkeys(tuple(p) for p in stand_in[e][~keep[e]]) if (e, q) not in known]
        n = max(len(t) for t in todo)
        lik = np.zeros(poses.shape[:2])
        if n:
            # every episode's candidates to score in one call (a short row repeats its first: ignored)
            rows = np.array([t + [t[0]] * (n - len(t)) if t else [tuple(poses[e, 0])] * n
                             for e, t in enumerate(todo)], dtype=np.float64)
            scores = super().log_likelihood(state, batch, rows)
            self.evaluated += sum(len(t) for t in todo)
            for e, t in enumerate(todo):
                kept = int(keep[e].sum())
                lik[e, keep[e]] = scores[e, :kept]
                for j, q in enumerate(t[kept:]):
                    known[(e, q)] = float(scores[e, kept + j])
        for e in range(poses.shape[0]):
            miss = np.flatnonzero(~keep[e])
            lik[e, miss] = [known[(e, tuple(p))] for p in stand_in[e, miss]]
        return lik + log_prior


class Gen(_Generative):
    name = network = "gen"
    default_config: ClassVar[dict[str, Any]] = {**_Generative.default_config, "preset": SHIPPED[name]}


class GenAtt(_Generative):
    name = network = "gen_att"
    default_config: ClassVar[dict[str, Any]] = {**_Generative.default_config, "preset": SHIPPED[name]}


class GenMap(_MAP):
    name, network = "gen_map", "gen"
    # the temperature fitted for MAP on the bundled weights' validation scenes (perf/fit_map_temperature.py ->
    # perf/results/map/gen_map_temperature.json); set "temperature" for other weights
    default_config: ClassVar[dict[str, Any]] = {**_MAP.default_config, "preset": SHIPPED[network],
                                                "temperature": {"5": 2.181, "10": 1.834, "20": 1.414},
                                                # chosen on validation: perf/results/map/gen_map_pruned_val.md
                                                "prune_nats": {"5": 1.0, "10": 1.0, "20": 1.0}}


class GenAttMap(_MAP):
    name, network = "gen_att_map", "gen_att"
    # the temperature fitted for MAP on the bundled weights' validation scenes (perf/fit_map_temperature.py ->
    # perf/results/map/gen_att_map_temperature.json); set "temperature" for other weights
    default_config: ClassVar[dict[str, Any]] = {**_MAP.default_config, "preset": SHIPPED[network],
                                                "temperature": {"5": 5.187, "10": 1.834, "20": 1.297},
                                                # chosen on validation: perf/results/map/gen_att_map_pruned_lattice_val.json
                                                "prune_nats": {"5": 1.0, "10": 2.0, "20": 4.0}}


class Disc(_Discriminative):
    name = network = "disc"
    default_config: ClassVar[dict[str, Any]] = {**_Discriminative.default_config, "preset": SHIPPED[name]}


class DiscAtt(_Discriminative):
    name = network = "disc_att"
    default_config: ClassVar[dict[str, Any]] = {**_Discriminative.default_config, "preset": SHIPPED[name]}
