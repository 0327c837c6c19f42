"""``PoseBelief``: what a localizer returns for a batch of episodes, as normalized log-probability maps.

Maps (all float, natural log, each summing to probability 1 per episode):
``xy`` (B, 100, 100) indexed [x cell, y cell]; ``z`` (B, 100); ``yaw`` (B, 360); ``pitch`` (B, 50).
A component a localizer does not estimate is ``None`` and is reported as absent, never scored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcloc.errors import McLocError

from .grids import PITCH, YAW, X, Y, Z

SHAPES = {"xy": (X.n, Y.n), "z": (Z.n,), "yaw": (YAW.n,), "pitch": (PITCH.n,)}
COMPONENTS = tuple(SHAPES)


class BeliefError(McLocError, ValueError):
    """A belief has the wrong shape, non-finite values or maps that do not sum to one; ``episode`` is the
    index in the batch of the episode at fault, where one is."""

    def __init__(self, message: str, episode: int | None = None):
        super().__init__(message, episode=episode)


def log_normalize(logits: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """Log-softmax over ``axes`` (float64), for turning scores into normalized log-probabilities."""
    a = np.asarray(logits, dtype=np.float64)
    m = np.max(a, axis=axes, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    lse = m + np.log(np.sum(np.exp(a - m), axis=axes, keepdims=True))
    return a - lse


@dataclass
class PoseBelief:
    """Log-probability maps over the paper's pose grids for a batch of episodes."""

    xy: np.ndarray | None = None
    z: np.ndarray | None = None
    yaw: np.ndarray | None = None
    pitch: np.ndarray | None = None

    @classmethod
    def from_logits(cls, xy: np.ndarray | None = None, z: np.ndarray | None = None, yaw: np.ndarray | None = None,
                    pitch: np.ndarray | None = None) -> PoseBelief:
        """Normalize unnormalized log-scores per episode into a belief."""
        return cls(xy=None if xy is None else log_normalize(xy, (1, 2)),
                   z=None if z is None else log_normalize(z, (1,)),
                   yaw=None if yaw is None else log_normalize(yaw, (1,)),
                   pitch=None if pitch is None else log_normalize(pitch, (1,)))

    @classmethod
    def uniform(cls, batch: int, components: tuple[str, ...] = COMPONENTS) -> PoseBelief:
        maps = {c: np.full((batch, *SHAPES[c]), -np.log(np.prod(SHAPES[c])), dtype=np.float64) for c in components}
        return cls(**maps)

    def present(self) -> tuple[str, ...]:
        return tuple(c for c in COMPONENTS if getattr(self, c) is not None)

    @property
    def batch(self) -> int:
        for c in self.present():
            return int(np.asarray(getattr(self, c)).shape[0])
        return 0

    def validate(self, batch: int, atol: float = 1e-3) -> None:
        """Raise :class:`BeliefError` naming the component and episode (index in the batch) at fault; a map's
        probabilities must sum to 1 within ``atol``."""
        if not self.present():
            raise BeliefError("the belief has no maps at all (xy, z, yaw and pitch are all None)")
        for c in self.present():
            a = np.asarray(getattr(self, c))
            want = (batch, *SHAPES[c])
            if a.shape != want:
                raise BeliefError(f"{c} map has shape {a.shape}, expected {want}")
            if not np.issubdtype(a.dtype, np.floating):
                raise BeliefError(f"{c} map has dtype {a.dtype}, expected floating point")
            flat = a.reshape(batch, -1)
            m = flat.max(axis=1)  # NaN and +inf propagate into the maximum: one pass finds them
            with np.errstate(invalid="ignore", over="ignore"):
                tmp = np.subtract(flat, np.where(np.isfinite(m), m, 0.0)[:, None])
                total = np.exp(tmp, out=tmp).sum(axis=1) * np.exp(m)  # one temporary, reused
            off = np.nonzero(~np.isfinite(total) | (np.abs(total - 1.0) > atol))[0]
            if off.size:
                ep = int(off[0])
                if np.isnan(flat[ep]).any() or np.isposinf(flat[ep]).any():
                    raise BeliefError(f"{c} map holds NaN or +inf", ep)
                raise BeliefError(f"{c} map is not normalized: its probabilities sum to {total[ep]:.6g} "
                                  f"(tolerance {atol:g})", ep)

    def select(self, i: int) -> PoseBelief:
        """The belief of episode ``i`` alone (batch of 1)."""
        return PoseBelief(**{c: np.asarray(getattr(self, c))[i:i + 1] for c in self.present()})

    @staticmethod
    def concat(beliefs: list[PoseBelief]) -> PoseBelief:
        comps = beliefs[0].present()
        return PoseBelief(**{c: np.concatenate([np.asarray(getattr(b, c)) for b in beliefs]) for c in comps})
