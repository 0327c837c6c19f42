"""Grid search that turns a generative localizer's likelihoods into pose beliefs, as the paper does.

The x, y search: every x, y cell centre is a candidate, with z, yaw and pitch fixed at the target's truth;
the yaw search: every yaw cell centre, with x, y, z and pitch at the truth. The log-likelihoods, under a flat
prior over the grid, are normalized into log-probability maps. z and pitch are not searched (absent).
Each search gets only its own conditioning (the truth with the searched components left out, NaN) and its
own ``encode`` call, so nothing of one search's conditioning reaches the other.

``mode="full"`` scores all 10,000 + 360 candidates. ``mode="coarse"`` (for the CPU) scores the centres of
4 x 4-cell blocks (625) and of 10-degree yaw blocks (36), then scores every cell of the ``refine`` best x, y
blocks (16 cells each) and of the 4 best yaw blocks; cells not refined take their block's score. Candidates
go to the plugin ``chunk`` per episode at a time. The harness feeds the candidates (:func:`search_scores`)
in the plugin's thread, built chunk by chunk from the conditioning, and assembles the maps
(:meth:`SearchScores.belief`) in its worker process.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .api import GenerativeLocalizer
from .belief import BeliefError, PoseBelief
from .episodes import EpisodeBatch
from .grids import YAW, X, Y

XY_BLOCK = 4
YAW_BLOCK = 10


class SearchStats:
    def __init__(self) -> None:
        self.candidates = 0
        self.seconds = 0.0


_COLUMN = {"x": 0, "y": 1, "z": 2, "yaw": 3, "pitch": 4}


def _candidates(truth: np.ndarray, lo: int, hi: int, **cols: np.ndarray) -> np.ndarray:
    """Candidates lo..hi (B, hi - lo, 5): the truth (B, 5) with the given columns replaced by (M,) values
    shared by all episodes or (B, M) values per episode."""
    part = np.empty((truth.shape[0], hi - lo, 5), dtype=np.float64)
    for name, c in _COLUMN.items():  # each column written once
        part[:, :, c] = cols[name][..., lo:hi] if name in cols else truth[:, c:c + 1]
    return part


def _score(model: GenerativeLocalizer, state: Any, batch: EpisodeBatch, chunk: int, stats: SearchStats,
           cond: np.ndarray, **cols: np.ndarray) -> np.ndarray:
    """log-likelihoods (B, M) of the candidates made of ``cond`` (B, 5) with ``cols`` replaced by (M,) values
    shared by all episodes or (B, M) values per episode, fed ``chunk`` per episode at a time (read-only)."""
    m = next(iter(cols.values())).shape[-1]
    out = np.empty((batch.size, m), dtype=np.float64)
    for s in range(0, m, chunk):
        part = _candidates(cond, s, min(s + chunk, m), **cols)
        part.flags.writeable = False
        t = time.perf_counter()
        ll = np.asarray(model.log_likelihood(state, batch, part), dtype=np.float64)
        stats.seconds += time.perf_counter() - t
        stats.candidates += part.shape[0] * part.shape[1]
        if ll.shape != part.shape[:2]:
            raise ValueError(f"log_likelihood returned shape {ll.shape} for {part.shape[:2]} candidates")
        out[:, s:s + chunk] = ll
    return out


def _encode(model: GenerativeLocalizer, batch: EpisodeBatch, stats: SearchStats) -> Any:
    t = time.perf_counter()
    state = model.encode(batch)
    stats.seconds += time.perf_counter() - t
    return state


@dataclass
class SearchScores:
    """A batch's candidate log-likelihoods as the search produced them; :meth:`belief` assembles the maps.

    Full search: ``xy`` (B, 10000) and ``yaw`` (B, 360). Coarse search: ``xy`` (B, 625) block scores with
    ``xy_cells`` (B, n) the flat x, y cells refined and ``xy_fine`` (B, n) their scores; ``yaw`` (B, 36) with
    ``yaw_cells`` and ``yaw_fine`` likewise."""

    mode: str
    xy: np.ndarray
    yaw: np.ndarray
    xy_cells: np.ndarray | None = None
    xy_fine: np.ndarray | None = None
    yaw_cells: np.ndarray | None = None
    yaw_fine: np.ndarray | None = None

    def check(self) -> None:
        """Raise :class:`BeliefError` naming the first episode whose candidate scores hold NaN or +inf, or are
        all -inf (the maps would not be probabilities); maps built from scores that pass are normalized."""
        for what, arrays in (("x, y", (self.xy, self.xy_fine)), ("yaw", (self.yaw, self.yaw_fine))):
            m = np.max([v.max(axis=1) for v in arrays if v is not None], axis=0)  # NaN and +inf propagate
            bad = np.flatnonzero(~np.isfinite(m))
            if bad.size:
                ep = int(bad[0])
                kind = "NaN or +inf" if np.isnan(m[ep]) or m[ep] > 0 else "-inf for every candidate"
                raise BeliefError(f"log_likelihood is {kind} (the {what} search)", ep)

    def belief(self) -> PoseBelief:
        """The normalized x, y and yaw maps (cells not refined take their block's score)."""
        b = self.xy.shape[0]
        if self.mode == "full":
            xy, yaw = self.xy.reshape(b, X.n, Y.n), self.yaw
        else:
            nb = X.n // XY_BLOCK
            xy = np.repeat(np.repeat(self.xy.reshape(b, nb, nb), XY_BLOCK, 1), XY_BLOCK, 2).reshape(b, -1)
            xy[np.arange(b)[:, None], self.xy_cells] = self.xy_fine
            xy = xy.reshape(b, X.n, Y.n)
            yaw = np.repeat(self.yaw, YAW_BLOCK, axis=1)
            yaw[np.arange(b)[:, None], self.yaw_cells] = self.yaw_fine
        return PoseBelief.from_logits(xy=xy, yaw=yaw)


@dataclass(frozen=True)
class SearchInput:
    """What one search gets: ``cond`` (B, 5), the true poses with the searched columns (x, y / yaw) set to NaN."""

    cond: np.ndarray


Conditioning = Callable[[str], SearchInput]
"""``conditioning("xy")`` / ``conditioning("yaw")``: the :class:`SearchInput` of that search alone."""


def search_xy(model: GenerativeLocalizer, batch: EpisodeBatch, inp: SearchInput, mode: str, chunk: int,
               refine: int, stats: SearchStats) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """x, y scores: full (B, 10000); coarse: block scores (B, 625), refined flat cells and their scores."""
    cond = inp.cond
    state = _encode(model, batch, stats)
    if mode == "full":
        gx, gy = np.meshgrid(X.centres, Y.centres, indexing="ij")
        return _score(model, state, batch, chunk, stats, cond, x=gx.ravel(), y=gy.ravel()), None, None
    b, nb = batch.size, X.n // XY_BLOCK
    bc = X.lo + (np.arange(nb) + 0.5) * XY_BLOCK * X.width
    gx, gy = np.meshgrid(bc, bc, indexing="ij")
    coarse = _score(model, state, batch, chunk, stats, cond, x=gx.ravel(), y=gy.ravel())
    best = np.argsort(-coarse, axis=1, kind="stable")[:, :refine]  # (B, refine) block indices
    bi, bj = np.divmod(best, nb)
    da, dc = np.repeat(np.arange(XY_BLOCK), XY_BLOCK), np.tile(np.arange(XY_BLOCK), XY_BLOCK)
    ci = (bi[:, :, None] * XY_BLOCK + da).reshape(b, -1)  # every cell of each refined block
    cj = (bj[:, :, None] * XY_BLOCK + dc).reshape(b, -1)
    fine = _score(model, state, batch, chunk, stats, cond, x=X.centres[ci], y=Y.centres[cj])
    return coarse, ci * Y.n + cj, fine


def search_yaw(model: GenerativeLocalizer, batch: EpisodeBatch, inp: SearchInput, mode: str, chunk: int,
                stats: SearchStats) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """yaw scores: full (B, 360); coarse: block scores (B, 36), refined cells and their scores."""
    cond = inp.cond
    state = _encode(model, batch, stats)
    if mode == "full":
        return _score(model, state, batch, chunk, stats, cond, yaw=YAW.centres), None, None
    ny = YAW.n // YAW_BLOCK
    ybc = YAW.lo + (np.arange(ny) + 0.5) * YAW_BLOCK * YAW.width
    ycoarse = _score(model, state, batch, chunk, stats, cond, yaw=ybc)
    ybest = np.argsort(-ycoarse, axis=1, kind="stable")[:, :4]
    yi = (ybest[:, :, None] * YAW_BLOCK + np.arange(YAW_BLOCK)).reshape(batch.size, -1)
    return ycoarse, yi, _score(model, state, batch, chunk, stats, cond, yaw=YAW.centres[yi])


def search_scores(model: GenerativeLocalizer, batch: EpisodeBatch, conditioning: Conditioning, mode: str = "full",
                  chunk: int = 2048, refine: int = 16, stats: SearchStats | None = None) -> SearchScores:
    """Feed the search's candidates to ``model`` for a batch of episodes: the x, y search, then the yaw search,
    each with its own ``encode`` call and only its own conditioning."""
    if mode not in ("full", "coarse"):
        raise ValueError(f"search mode must be 'full' or 'coarse', got {mode!r}")
    stats = stats or SearchStats()
    xy, xy_cells, xy_fine = search_xy(model, batch, conditioning("xy"), mode, chunk, refine, stats)
    yaw, yaw_cells, yaw_fine = search_yaw(model, batch, conditioning("yaw"), mode, chunk, stats)
    return SearchScores(mode, xy, yaw, xy_cells, xy_fine, yaw_cells, yaw_fine)


def conditioning_of(truth: np.ndarray) -> Conditioning:
    """The conditioning of a search from true poses (B, 5): the truth less the searched columns."""
    truth = np.asarray(truth, dtype=np.float64)

    def cond(which: str) -> SearchInput:
        return SearchInput(masked(truth, which))
    return cond


def masked(truth: np.ndarray, which: str) -> np.ndarray:
    """The truth (B, 5) with the columns that search ``which`` looks for set to NaN."""
    c = np.array(truth, dtype=np.float64, copy=True)
    c[:, list(SEARCHED[which])] = np.nan
    return c


SEARCHED = {"xy": (0, 1), "yaw": (3,)}


def grid_search(model: GenerativeLocalizer, batch: EpisodeBatch, truth: np.ndarray, mode: str = "full",
                chunk: int = 2048, refine: int = 16, stats: SearchStats | None = None) -> PoseBelief:
    """The x, y and yaw maps of a generative localizer for a batch of episodes with true poses (B, 5), all in
    one thread (the harness keeps the truth out of the plugin's frames instead)."""
    return search_scores(model, batch, conditioning_of(truth), mode, chunk, refine, stats).belief()
