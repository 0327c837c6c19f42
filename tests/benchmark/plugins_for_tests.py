"""Localizers used only by the tests: oracles that read the truth, and broken plugins."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from benchmark.api import DiscriminativeLocalizer, GenerativeLocalizer
from benchmark.belief import SHAPES, PoseBelief
from benchmark.episodes import EpisodeBatch
from benchmark.grids import PITCH, YAW, X, Y, Z
from walker.reader import WalkDataset

EPS = 1e-6


def _truth(data: str, batch: EpisodeBatch) -> np.ndarray:
    ds = WalkDataset(data)
    return np.stack([ds.scene("test", s.scene, frames=[s.target]).poses[0] for s in batch.specs]).astype(np.float64)


def _delta(shape: tuple[int, ...], idx: tuple[int, ...]) -> np.ndarray:
    n = int(np.prod(shape))
    m = np.full(shape, np.log(EPS / (n - 1)))
    m[idx] = np.log1p(-EPS)
    return m


class Oracle(DiscriminativeLocalizer):
    """Puts probability 1 - 1e-6 on the true cell of every component."""

    name = "oracle"
    default_config = {"data": ""}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        t = _truth(self.config["data"], batch)
        return PoseBelief(
            xy=np.stack([_delta(SHAPES["xy"], (int(X.index(p[0])), int(Y.index(p[1])))) for p in t]),
            z=np.stack([_delta(SHAPES["z"], (int(Z.index(p[2])),)) for p in t]),
            yaw=np.stack([_delta(SHAPES["yaw"], (int(YAW.index(p[3])),)) for p in t]),
            pitch=np.stack([_delta(SHAPES["pitch"], (int(PITCH.index(p[4])),)) for p in t]))


class OracleGenerative(GenerativeLocalizer):
    """Likelihood peaked at the true pose: the grid search must find the true cells."""

    name = "oracle_generative"
    default_config = {"data": ""}

    def encode(self, batch: EpisodeBatch) -> Any:
        return _truth(self.config["data"], batch)

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        d = np.sum((poses[..., :2] - state[:, None, :2]) ** 2, -1)
        dyaw = np.radians((poses[..., 3] - state[:, None, 3] + 180) % 360 - 180)
        return -d / 0.001 - dyaw**2 / 0.01


class Raises(DiscriminativeLocalizer):
    name = "raises"
    default_config = {"scene": 1}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        if any(s.scene == self.config["scene"] for s in batch.specs):
            raise RuntimeError("boom")
        return PoseBelief.uniform(batch.size)


class WrongShape(DiscriminativeLocalizer):
    name = "wrong_shape"

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        return PoseBelief(xy=np.zeros((batch.size, 10, 10)))


class NaNs(DiscriminativeLocalizer):
    name = "nans"

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        b = PoseBelief.uniform(batch.size)
        b.yaw[-1, 3] = np.nan
        return b


class Unnormalized(DiscriminativeLocalizer):
    name = "unnormalized"

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        b = PoseBelief.uniform(batch.size)
        b.xy = b.xy + 1.0
        return b


class Flaky(DiscriminativeLocalizer):
    """Uniform, but logs each episode it scores to $MCLOC_TEST_LOG and fails on scene $MCLOC_TEST_FAIL (k=10)."""

    name = "flaky"

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        fail = os.environ.get("MCLOC_TEST_FAIL")
        if fail is not None and any(s.scene == int(fail) and s.k == 10 for s in batch.specs):
            raise RuntimeError("interrupted")
        with open(os.environ["MCLOC_TEST_LOG"], "a") as f:
            for s in batch.specs:
                f.write(s.key() + "\n")
        return PoseBelief.uniform(batch.size)


class GenerativeNaN(GenerativeLocalizer):
    """A finite likelihood except for one candidate of scene 1's episode: NaN."""

    name = "generative_nan"

    def encode(self, batch: EpisodeBatch) -> Any:
        return np.array([s.scene for s in batch.specs])

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        out = -np.sum(poses[..., :2] ** 2, -1)
        out[state == 1, -1] = np.nan
        return out


class GenerativeImpossible(GenerativeLocalizer):
    """Every candidate of scene 0's episode has likelihood 0 (log -inf): no map can be made of it."""

    name = "generative_impossible"

    def encode(self, batch: EpisodeBatch) -> Any:
        return np.array([s.scene for s in batch.specs])

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        out = -np.sum(poses[..., :2] ** 2, -1)
        out[state == 0] = -np.inf
        return out


class GenerativeRulesOut(GenerativeLocalizer):
    """A valid plugin that gives likelihood 0 (log -inf) to every pose with x > 0.3."""

    name = "generative_rules_out"

    def encode(self, batch: EpisodeBatch) -> Any:
        return None

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        return np.where(poses[..., 0] > 0.3, -np.inf, -np.sum(poses[..., :2] ** 2, -1))
