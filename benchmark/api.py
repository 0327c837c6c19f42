"""The localizer plugin contract. A plugin subclasses one of the two kinds below (docs/plugins.md).

Discriminative: ``localize(batch) -> PoseBelief`` (log-probability maps over the pose grids).
Generative: ``encode(batch) -> state`` once per search of a batch of episodes, then
``log_likelihood(state, batch, poses) -> (B, M)``: log p(target image | candidate pose, context) for M
candidate poses per episode; the harness turns these into maps by grid search (docs/benchmark.md).

A plugin declares ``name``, ``kind``, ``default_config`` (the caller's config is merged over it; unknown keys
are refused) and ``devices`` (which ``--device`` values it supports: ``"cuda"`` admits ``cuda:N``). The
methods a kind requires are abstract, so an incomplete plugin fails when it is constructed.
"""

from __future__ import annotations

import difflib
import math
import re
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from mcloc.errors import McLocError
from mcloc.values import same_scalar_type

from .belief import PoseBelief
from .episodes import EpisodeBatch

KINDS = ("discriminative", "generative")


DEFAULT_MAX_CANDIDATES = 32768  # candidates per log_likelihood call unless a plugin says otherwise

class LocalizerError(McLocError):
    """A localizer is misdeclared, misconfigured, or failed; the message names it (and the episode)."""


def merge_config(defaults: dict[str, Any], config: dict[str, Any] | None, owner: str) -> dict[str, Any]:
    """``config`` merged over ``defaults``; keys that ``defaults`` lacks are refused with a suggestion."""
    config = dict(config or {})
    unknown = [k for k in config if k not in defaults]
    if unknown:
        hints = []
        for k in unknown:
            close = difflib.get_close_matches(k, list(defaults), n=1)
            hints.append(repr(k) + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise LocalizerError(f"{owner}: unknown config key(s) {', '.join(hints)}; "
                             f"valid keys: {', '.join(sorted(defaults)) or '(none)'}")
    for k, v in config.items():
        d = defaults[k]
        if not same_scalar_type(d, v):
            raise LocalizerError(f"{owner}: config key {k!r} must be {type(d).__name__} like its default {d!r}, "
                                 f"got {v!r}")
    return {**defaults, **config}


def check_positive(config: dict[str, Any], keys: tuple[str, ...], owner: str) -> None:
    """Each of ``keys`` must be a finite number > 0."""
    for k in keys:
        v = config[k]
        if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise LocalizerError(f"{owner}: config key {k!r} must be a finite number > 0, got {v!r}")


NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def check_name(name: object, owner: str) -> None:
    """A plugin's name becomes a folder under ``--out``: letters, digits, ``_ . -``, not starting with a dot."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise LocalizerError(f"{owner}: name must be a non-empty string of letters, digits, '_', '.', '-' not "
                             f"starting with '.' or '-' (it names the results folder), got {name!r}")


class Localizer(ABC):  # noqa: B024 - its kinds below declare the abstract methods
    """Base of every localizer plugin."""

    name: ClassVar[str] = ""
    kind: ClassVar[str] = ""
    default_config: ClassVar[dict[str, Any]] = {}
    devices: ClassVar[tuple[str, ...]] = ("cpu",)
    positive_config: ClassVar[tuple[str, ...]] = ()
    """Config keys that must be finite numbers > 0 (checked when the plugin is built)."""
    requires_checkpoint: ClassVar[bool] = False
    """True for a learned model: the benchmark refuses to score it without ``--checkpoint`` or a
    :meth:`default_checkpoint` (its untrained weights still serve the conformance checker)."""
    checkpoint_path: Path | None = None
    """The checkpoint the harness loaded into this instance (set by ``harness.make_localizer``)."""

    @classmethod
    def checkpoint_help(cls) -> str:
        """What the error says when a model that needs a checkpoint is run without one."""
        return f"{cls.name} needs trained weights: pass --checkpoint"

    def __init__(self, config: dict[str, Any] | None = None, device: str = "cpu"):
        owner = self.name or type(self).__name__
        if device not in self.devices and device.split(":")[0] not in self.devices:
            raise LocalizerError(f"{owner} does not run on {device!r}; it supports {', '.join(self.devices)}")
        self.config = merge_config(dict(self.default_config), config, owner)
        check_positive(self.config, self.positive_config, owner)
        self.device = device

    def load_checkpoint(self, path: Path) -> None:
        """Load trained weights; localizers without any raise."""
        raise LocalizerError(f"{self.name} takes no checkpoint")

    def default_checkpoint(self) -> Path | None:
        """Weights shipped with the plugin, loaded when no ``--checkpoint`` is given (None: none ship)."""
        return None

    def checkpoint_fingerprint(self) -> str | None:
        """The fingerprint of the dataset the loaded weights were trained on, when known (the report names a
        mismatch with the scored dataset)."""
        return None


class DiscriminativeLocalizer(Localizer):
    """Returns pose beliefs directly."""

    kind: ClassVar[str] = "discriminative"

    @abstractmethod
    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        """Log-probability maps for every episode of ``batch``."""


class GenerativeLocalizer(Localizer):
    """Scores candidate poses by the likelihood of the target image."""

    kind: ClassVar[str] = "generative"
    max_candidates: ClassVar[int] = DEFAULT_MAX_CANDIDATES
    """The most candidates (episodes x candidates per episode) one ``log_likelihood`` call receives."""

    def encode(self, batch: EpisodeBatch) -> Any:
        """Process the context (e.g. a GQN scene representation); called afresh for each search of a batch,
        so no state crosses searches or batches."""
        return None

    @abstractmethod
    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        """log p(target image | pose, context), shape (B, M), for candidate poses (B, M, 5): x, y, z in the
        episode frame (as ``batch.context_poses``), yaw and pitch in degrees."""
