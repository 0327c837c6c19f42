"""``check_localizer``: the public conformance check every localizer must pass (run by the test suite over
every registered localizer, and by ``mcloc-bench validate --model X``).

It is a list of named checks (:data:`CHECKS`) run in order on synthetic episodes (seeded random images and
poses; no dataset needed), through the harness's own calling code (:mod:`benchmark.calls`). Comparisons
allow ``|a - b| <= ATOL + RTOL * |b|`` (log-probabilities and log-likelihoods, in nats), enough for bf16
and GPU kernels whose summation order varies. ``quick=True`` runs the cheap checks only (one coarse-search
batch of two episodes and what can reuse it), for models whose full checks take minutes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .api import KINDS, GenerativeLocalizer, Localizer, LocalizerError, check_name
from .belief import PoseBelief
from .calls import Caller, validate
from .episodes import EpisodeBatch, episode_key
from .search import SearchPlan, conditioning_of, one_search

RTOL = 1e-3
ATOL = 1e-3

# candidates per episode per call in the checks: a prime, so that chunk edges fall anywhere in the grids
CHECK_CHUNK = 257


def synthetic_batch(b: int = 3, k: int = 5, size: int = 32, seed: int = 0) -> tuple[EpisodeBatch, np.ndarray]:
    """Random episodes (images in [0, 1], poses inside the grids, read-only) and their true target poses."""
    rng = np.random.default_rng([seed, k])

    def poses(*shape: int) -> np.ndarray:
        return np.stack([rng.uniform(-0.8, 0.8, shape), rng.uniform(-0.8, 0.8, shape), rng.uniform(-0.3, 0.3, shape),
                         rng.uniform(-180, 180, shape), rng.uniform(-20, 30, shape)], -1)

    batch = EpisodeBatch.of(rng.random((b, k, 3, size, size), dtype=np.float32), poses(b, k),
                            rng.random((b, 3, size, size), dtype=np.float32), [episode_key(k, i) for i in range(b)])
    return batch, poses(b)


def _same(a: Any, b: Any, what: str, name: str) -> None:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or not np.allclose(a, b, rtol=RTOL, atol=ATOL, equal_nan=True):
        raise LocalizerError(f"{name}: {what}")


def _beliefs_equal(x: PoseBelief, y: PoseBelief, what: str, name: str) -> None:
    if x.present() != y.present():
        raise LocalizerError(f"{name}: {what} (components {x.present()} vs {y.present()})")
    for c in x.present():
        _same(getattr(x, c), getattr(y, c), f"{what} ({c} map differs)", name)


@dataclass
class Context:
    """What the checks share: the class, an instance, the synthetic episodes and the first result."""

    cls: type[Localizer]
    obj: Localizer
    label: str
    config: dict[str, Any] | None
    device: str
    quick: bool
    batch: EpisodeBatch
    truth: np.ndarray
    first: PoseBelief | None = None
    components: tuple[str, ...] = field(default=())

    @property
    def generative(self) -> bool:
        return isinstance(self.obj, GenerativeLocalizer)

    def fresh(self) -> Localizer:
        return self.cls(config=self.config, device=self.device)

    def beliefs(self, batch: EpisodeBatch, truth: np.ndarray, obj: Localizer | None = None,
                search: str = "coarse") -> PoseBelief:
        cond = conditioning_of(truth)
        caller = Caller(obj or self.obj, SearchPlan(search, chunk=CHECK_CHUNK))
        out = caller.output(batch, cond, lambda i: conditioning_of(truth[i:i + 1]))
        return validate(self.label, out, batch.keys)


def _declaration(c: Context) -> None:
    check_name(c.cls.name, c.label)
    if c.cls.kind not in KINDS:
        raise LocalizerError(f"{c.label}: kind must be one of {KINDS}, got {c.cls.kind!r}")
    if not isinstance(c.cls.default_config, dict):
        raise LocalizerError(f"{c.label}: default_config must be a dict")
    if not c.cls.devices or not all(isinstance(d, str) for d in c.cls.devices):
        raise LocalizerError(f"{c.label}: devices must be a non-empty tuple of device names")


def _unknown_config(c: Context) -> None:
    try:
        c.cls(config={"__not_a_key__": 1}, device=c.device)
    except LocalizerError:
        return
    raise LocalizerError(f"{c.label}: accepted an unknown config key; call Localizer.__init__ to merge configs")


def _valid_maps(c: Context) -> None:
    c.first = c.beliefs(c.batch, c.truth)
    c.components = c.first.present()


def _deterministic(c: Context) -> None:
    _beliefs_equal(c.first, c.beliefs(c.batch, c.truth), "not deterministic: the same episodes gave different maps",
                   c.label)


def _batch_independent(c: Context) -> None:
    _beliefs_equal(c.first.select(1), c.beliefs(c.batch.subset([1]), c.truth[1:2]),
                   "not batch independent: an episode's maps change with the other episodes in its batch", c.label)


def _inputs_unchanged(c: Context) -> None:
    batch, truth = synthetic_batch(c.batch.size)  # its own copy: a plugin that mutates cannot hide it
    before = [np.array(a) for a in (batch.context_images, batch.context_poses, batch.target_images)]
    c.beliefs(batch, truth)
    after = (batch.context_images, batch.context_poses, batch.target_images)
    for name, a, b in zip(("context_images", "context_poses", "target_images"), before, after, strict=True):
        if not np.array_equal(a, b, equal_nan=True):
            raise LocalizerError(f"{c.label}: changed its input batch.{name} (inputs are read-only; copy them first)")


def _fresh_instances_agree(c: Context) -> None:
    _beliefs_equal(c.beliefs(c.batch, c.truth, c.fresh()), c.beliefs(c.batch, c.truth, c.fresh()),
                   "two fresh instances with the same config gave different maps", c.label)


def _several_context_sizes(c: Context) -> None:
    for k in (1, 20):
        batch, truth = synthetic_batch(2, k, seed=1)
        c.beliefs(batch, truth)


def _full_search(c: Context) -> None:
    c.beliefs(c.batch.subset([0]), c.truth[:1], search="full")


def _search_isolation(c: Context) -> None:
    """A search's scores do not depend on whether the other search ran before it (on the same instance)."""
    cond = conditioning_of(c.truth)
    for first, second in (("xy", "yaw"), ("yaw", "xy")):
        alone = _one_search(second, c.fresh(), c.batch, cond)
        obj = c.fresh()
        _one_search(first, obj, c.batch, cond)
        after = _one_search(second, obj, c.batch, cond)
        which = "yaw" if second == "yaw" else "x, y"
        for a, b in zip(alone, after, strict=True):
            if (a is None) != (b is None) or (a is not None and not np.allclose(a, b, rtol=RTOL, atol=ATOL)):
                raise LocalizerError(f"{c.label}: the {which} search's scores change when the other search ran "
                                     "before it: state crosses searches (keep each search's state in encode's result)")


def _one_search(which: str, obj: Localizer, batch: EpisodeBatch, cond: Any) -> tuple[Any, ...]:
    return one_search(which, obj, batch, cond(which), SearchPlan("coarse", chunk=CHECK_CHUNK))  # type: ignore[arg-type]


def _chunking(c: Context) -> None:
    obj = c.obj
    state = obj.encode(c.batch)  # type: ignore[attr-defined]
    cand = np.repeat(c.truth[:, None], 7, 1)
    cand[:, :, 0] += np.linspace(-0.5, 0.5, 7)
    ll = np.asarray(obj.log_likelihood(state, c.batch, cand))  # type: ignore[attr-defined]
    if ll.shape != (c.batch.size, 7):
        raise LocalizerError(f"{c.label}: log_likelihood returned shape {ll.shape}, expected {(c.batch.size, 7)}")
    if np.isnan(ll).any() or np.isposinf(ll).any():  # -inf is allowed: a pose the model rules out
        raise LocalizerError(f"{c.label}: log_likelihood returned NaN or +inf")
    parts = np.concatenate([obj.log_likelihood(state, c.batch, cand[:, :3]),  # type: ignore[attr-defined]
                            obj.log_likelihood(state, c.batch, cand[:, 3:])], axis=1)  # type: ignore[attr-defined]
    _same(ll, parts, "candidate scores depend on how candidates are split into calls", c.label)


@dataclass(frozen=True)
class Check:
    name: str
    run: Callable[[Context], None]
    quick: bool = True            # also under quick=True
    generative_only: bool = False


CHECKS: tuple[Check, ...] = (
    Check("declaration", _declaration),
    Check("unknown config refused", _unknown_config),
    Check("inputs not mutated", _inputs_unchanged),
    Check("shapes, finite, normalized", _valid_maps),
    Check("deterministic", _deterministic),
    Check("batch independent", _batch_independent),
    Check("fresh instances agree", _fresh_instances_agree, quick=False),
    Check("context sizes 1 and 20", _several_context_sizes, quick=False),
    Check("full search", _full_search, quick=False, generative_only=True),
    Check("search isolation", _search_isolation, generative_only=True),
    Check("candidate chunking independent", _chunking, generative_only=True),
)


def check_localizer(model: Localizer | type[Localizer], config: dict[str, Any] | None = None, device: str = "cpu",
                    quick: bool = False) -> dict[str, Any]:
    """Run the conformance checks; raises :class:`LocalizerError` naming the first problem, else returns a
    short report (name, kind, components, checks passed, checks skipped)."""
    cls = model if isinstance(model, type) else type(model)
    label = getattr(cls, "name", "") or getattr(cls, "__name__", repr(cls))
    if not (isinstance(cls, type) and issubclass(cls, Localizer)):
        raise LocalizerError(f"{label}: not a benchmark.Localizer subclass")
    config = model.config if isinstance(model, Localizer) else config
    try:
        obj = model if isinstance(model, Localizer) else cls(config=config, device=device)
    except TypeError as e:
        raise LocalizerError(f"{label}: cannot be constructed: {e}") from e
    batch, truth = synthetic_batch(2 if quick else 3)
    ctx = Context(cls, obj, label, config, device, quick, batch, truth)
    passed, skipped = [], []
    for check in CHECKS:
        if (check.generative_only and not ctx.generative) or (quick and not check.quick):
            skipped.append(check.name)
            continue
        check.run(ctx)
        passed.append(check.name)
    return {"name": cls.name, "kind": cls.kind, "components": list(ctx.components), "checks": passed, "skipped": skipped}
