"""Grid search that turns a generative localizer's likelihoods into pose beliefs, as the paper does.

The x, y map: every x, y cell centre is a candidate, with z, yaw and pitch fixed at the target's truth; the
yaw map: every yaw cell centre, with x, y, z and pitch at the truth. The log-likelihoods, under a flat prior
over the grid, are normalized into log-probability maps. z and pitch are not searched (absent).

``mode="full"`` scores all 10,000 + 360 candidates. ``mode="coarse"`` (for the CPU) scores the centres of
4 x 4-cell blocks (625) and of 10-degree yaw blocks (36), then scores every cell of the ``refine`` best x, y
blocks (16 cells each) and of the 4 best yaw blocks; cells not refined take their block's score. Candidates
go to the plugin ``batch`` at a time; the context is encoded once per batch of episodes.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .api import GenerativeLocalizer
from .belief import PoseBelief, log_normalize
from .episodes import EpisodeBatch
from .grids import YAW, X, Y

XY_BLOCK = 4
YAW_BLOCK = 10


class SearchStats:
    def __init__(self) -> None:
        self.candidates = 0
        self.seconds = 0.0


def _score(model: GenerativeLocalizer, state: Any, batch: EpisodeBatch, poses: np.ndarray, chunk: int,
           stats: SearchStats) -> np.ndarray:
    """log-likelihoods (B, M) for candidate poses (B, M, 5), fed in chunks of ``chunk`` candidates."""
    b, m = poses.shape[:2]
    out = np.empty((b, m), dtype=np.float64)
    for s in range(0, m, chunk):
        part = poses[:, s:s + chunk]
        t = time.perf_counter()
        ll = np.asarray(model.log_likelihood(state, batch, part), dtype=np.float64)
        stats.seconds += time.perf_counter() - t
        stats.candidates += part.shape[0] * part.shape[1]
        if ll.shape != part.shape[:2]:
            raise ValueError(f"log_likelihood returned shape {ll.shape} for {part.shape[:2]} candidates")
        out[:, s:s + chunk] = ll
    return out


def _with(truth: np.ndarray, m: int, **cols: np.ndarray) -> np.ndarray:
    """Candidates (B, M, 5): the truth repeated M times with the given columns replaced by (M,) values
    shared by all episodes or (B, M) values per episode."""
    c = np.repeat(truth[:, None, :], m, axis=1).astype(np.float64)
    idx = {"x": 0, "y": 1, "z": 2, "yaw": 3, "pitch": 4}
    for k, v in cols.items():
        c[:, :, idx[k]] = v
    return c


def grid_search(model: GenerativeLocalizer, batch: EpisodeBatch, truth: np.ndarray, mode: str = "full",
                chunk: int = 2048, refine: int = 16, stats: SearchStats | None = None) -> PoseBelief:
    """The x, y and yaw maps of a generative localizer for a batch of episodes with true poses (B, 5)."""
    stats = stats or SearchStats()
    t = time.perf_counter()
    state = model.encode(batch)
    stats.seconds += time.perf_counter() - t
    b = batch.size
    xs, ys, yaws = X.centres, Y.centres, YAW.centres
    if mode == "full":
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        xy = _score(model, state, batch, _with(truth, gx.size, x=gx.ravel(), y=gy.ravel()), chunk, stats)
        xy = xy.reshape(b, X.n, Y.n)
        yaw = _score(model, state, batch, _with(truth, YAW.n, yaw=yaws), chunk, stats)
    elif mode == "coarse":
        nb = X.n // XY_BLOCK
        bc = X.lo + (np.arange(nb) + 0.5) * XY_BLOCK * X.width
        gx, gy = np.meshgrid(bc, bc, indexing="ij")
        coarse = _score(model, state, batch, _with(truth, gx.size, x=gx.ravel(), y=gy.ravel()), chunk, stats)
        xy = np.repeat(np.repeat(coarse.reshape(b, nb, nb), XY_BLOCK, 1), XY_BLOCK, 2)
        best = np.argsort(-coarse, axis=1)[:, :refine]  # (B, refine) block indices
        bi, bj = np.divmod(best, nb)
        da, dc = np.repeat(np.arange(XY_BLOCK), XY_BLOCK), np.tile(np.arange(XY_BLOCK), XY_BLOCK)
        ci = (bi[:, :, None] * XY_BLOCK + da).reshape(b, -1)  # every cell of each refined block
        cj = (bj[:, :, None] * XY_BLOCK + dc).reshape(b, -1)
        fine = _score(model, state, batch, _with(truth, ci.shape[1], x=xs[ci], y=ys[cj]), chunk, stats)
        xy[np.arange(b)[:, None], ci, cj] = fine
        ny = YAW.n // YAW_BLOCK
        ybc = YAW.lo + (np.arange(ny) + 0.5) * YAW_BLOCK * YAW.width
        ycoarse = _score(model, state, batch, _with(truth, ny, yaw=ybc), chunk, stats)
        yaw = np.repeat(ycoarse, YAW_BLOCK, axis=1)
        ybest = np.argsort(-ycoarse, axis=1)[:, :4]
        yi = (ybest[:, :, None] * YAW_BLOCK + np.arange(YAW_BLOCK)).reshape(b, -1)
        yaw[np.arange(b)[:, None], yi] = _score(model, state, batch, _with(truth, yi.shape[1], yaw=yaws[yi]), chunk, stats)
    else:
        raise ValueError(f"search mode must be 'full' or 'coarse', got {mode!r}")
    return PoseBelief(xy=log_normalize(xy, (1, 2)), yaw=log_normalize(yaw, (1,)))
