"""``check_localizer``: the public conformance check every localizer must pass (run by the test suite over
every registered localizer, and by ``mcloc-bench validate --model X``).

It feeds synthetic episodes (seeded random images and poses; no dataset needed) and checks: the declared
name, kind, config and devices; output shapes; finite, normalized maps; determinism (the same input twice
gives the same output); batch independence (an episode's result does not depend on the other episodes in
its batch); for generative plugins also that candidates scored in one call or split over several agree.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .api import KINDS, GenerativeLocalizer, Localizer, LocalizerError
from .belief import PoseBelief
from .episodes import EpisodeBatch, EpisodeSpec
from .harness import Scorer


def synthetic_batch(b: int = 3, k: int = 5, size: int = 32, seed: int = 0) -> tuple[EpisodeBatch, np.ndarray]:
    """Random episodes (images in [0, 1], poses inside the grids) and their true target poses."""
    rng = np.random.default_rng(seed)

    def poses(*shape: int) -> np.ndarray:
        return np.stack([rng.uniform(-0.8, 0.8, shape), rng.uniform(-0.8, 0.8, shape), rng.uniform(-0.3, 0.3, shape),
                         rng.uniform(-180, 180, shape), rng.uniform(-20, 30, shape)], -1)

    batch = EpisodeBatch(context_images=rng.random((b, k, 3, size, size), dtype=np.float32), context_poses=poses(b, k),
                         target_images=rng.random((b, 3, size, size), dtype=np.float32),
                         specs=[EpisodeSpec(k=k, scene=i, context=tuple(range(k)), target=k) for i in range(b)])
    return batch, poses(b)


def _same(a: np.ndarray, b: np.ndarray, what: str, name: str, atol: float = 1e-6) -> None:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or not np.allclose(a, b, atol=atol, rtol=0, equal_nan=True):
        raise LocalizerError(f"{name}: {what}")


def _beliefs_equal(x: PoseBelief, y: PoseBelief, what: str, name: str) -> None:
    if x.present() != y.present():
        raise LocalizerError(f"{name}: {what} (components {x.present()} vs {y.present()})")
    for c in x.present():
        _same(getattr(x, c), getattr(y, c), f"{what} ({c} map differs)", name)


def check_localizer(model: Localizer | type[Localizer], config: dict[str, Any] | None = None,
                    device: str = "cpu") -> dict[str, Any]:
    """Run the conformance checks; raises :class:`LocalizerError` naming the first problem, else returns a
    short report (name, kind, components, checks passed)."""
    cls = model if isinstance(model, type) else type(model)
    label = getattr(cls, "name", "") or cls.__name__
    if not (isinstance(cls, type) and issubclass(cls, Localizer)):
        raise LocalizerError(f"{label}: not a benchmark.Localizer subclass")
    if not isinstance(cls.name, str) or not cls.name:
        raise LocalizerError(f"{label}: the class must set a non-empty string name")
    if cls.kind not in KINDS:
        raise LocalizerError(f"{label}: kind must be one of {KINDS}, got {cls.kind!r}")
    if not isinstance(cls.default_config, dict):
        raise LocalizerError(f"{label}: default_config must be a dict")
    if not cls.devices or not all(isinstance(d, str) for d in cls.devices):
        raise LocalizerError(f"{label}: devices must be a non-empty tuple of device names")
    try:
        cls(config={"__not_a_key__": 1}, device=device)
    except LocalizerError:
        pass
    else:
        raise LocalizerError(f"{label}: accepted an unknown config key; call Localizer.__init__ to merge configs")
    obj = model if isinstance(model, Localizer) else cls(config=config, device=device)
    checks = []
    batch, truth = synthetic_batch()
    one = batch.subset([1])

    # The harness's own calling and validation (generative plugins through the coarse grid search).
    run = Scorer(obj, search="coarse", chunk=257).beliefs
    b1 = run(batch, truth)
    checks.append("shapes, finite, normalized")
    _beliefs_equal(b1, run(batch, truth), "not deterministic: the same episodes gave different maps", label)
    checks.append("deterministic")
    _beliefs_equal(b1.select(1), run(one, truth[1:2]), "not batch independent: an episode's maps change "
                   "with the other episodes in its batch", label)
    checks.append("batch independent")
    if isinstance(obj, GenerativeLocalizer):
        state = obj.encode(batch)
        cand = np.repeat(truth[:, None], 7, 1)
        cand[:, :, 0] += np.linspace(-0.5, 0.5, 7)
        ll = np.asarray(obj.log_likelihood(state, batch, cand))
        if ll.shape != (batch.size, 7):
            raise LocalizerError(f"{label}: log_likelihood returned shape {ll.shape}, expected {(batch.size, 7)}")
        if np.isnan(ll).any() or np.isposinf(ll).any():  # -inf is allowed: a pose the model rules out
            raise LocalizerError(f"{label}: log_likelihood returned NaN or +inf")
        parts = np.concatenate([obj.log_likelihood(state, batch, cand[:, :3]),
                                obj.log_likelihood(state, batch, cand[:, 3:])], axis=1)
        _same(ll, parts, "candidate scores depend on how candidates are split into calls", label)
        checks.append("candidate chunking independent")
    return {"name": cls.name, "kind": cls.kind, "components": list(b1.present()), "checks": checks}
