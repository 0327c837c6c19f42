"""The far-miss diagnostic of a generative localizer: where its maximum-likelihood x, y cell lands, and whether
its likelihood knows where the context cannot show the target.

For each episode (validation scenes only: :func:`baselines.gqn.calibrate.validation_specs`), from the score of
every x, y cell (the full search's table):

- the ML cell's distance to the truth and to the nearest context position (normalized units);
- a *far miss*: the ML cell lies more than :data:`FAR` from the truth;
- the ELBO margin: the ML cell's score minus the truth cell's (nats, >= 0; 0 when the ML cell is the truth's);
- the mean score of the cells at each distance from the nearest context position (:data:`BINS`), less the mean
  of the nearest bin. A model that knows where it cannot see scores the unexplored cells lower than those near
  the context; one that scores them higher explains any target there (a blurry guess beats the sharp view at
  the truth), and its misses land far from every context pose.

:func:`summarize` gives per context size the far-miss rate, the mean margin, the per-bin curve and a verdict:
the diagnostic passes where the far-miss rate is at most ``max_far`` and the farthest bin scores below the
nearest. ``perf/far_misses.py`` records a checkpoint's tables and prints the report.

A table may leave cells unscored (NaN): :func:`lattice` keeps every ``n``-th cell in x and y and the truth's,
the diagnostic's cheap form (1/16 of the candidates at n = 4), whose ML cell is the best of those.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmark.grids import X, Y

FAR = 0.15          # normalized units: an ML cell farther than this from the truth is a far miss
BINS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, np.inf)   # distance from the nearest context position
MAX_FAR = 0.2       # the verdict's largest far-miss rate

_CX, _CY = np.meshgrid(X.centres, Y.centres, indexing="ij")


def context_distance(context: np.ndarray) -> np.ndarray:
    """(100, 100): each x, y cell centre's distance to the nearest of the context positions (k, >=2)."""
    d = np.hypot(_CX[..., None] - context[:, 0], _CY[..., None] - context[:, 1])
    return d.min(-1)


def lattice_mask(truth: np.ndarray, n: int) -> np.ndarray:
    """(100, 100) bool: the cells of the lattice of every ``n``-th cell (from n // 2) and the truth's cell."""
    keep = np.zeros((X.n, Y.n), dtype=bool)
    keep[n // 2::n, n // 2::n] = True
    keep[int(X.index(truth[0])), int(Y.index(truth[1]))] = True
    return keep


def lattice(xy: np.ndarray, truth: np.ndarray, n: int) -> np.ndarray:
    """``xy`` with every cell off :func:`lattice_mask` set to NaN."""
    return np.where(lattice_mask(truth, n), xy, np.nan)


def episode(xy: np.ndarray, truth: np.ndarray, context: np.ndarray) -> dict[str, Any]:
    """The diagnostic of one episode from its x, y cell scores ``xy`` (100, 100; NaN: not scored, the truth's
    cell scored), true pose (5,) and context poses (k, 5), all in the episode frame."""
    i, j = np.unravel_index(int(np.nanargmax(xy)), xy.shape)   # the first of equal maxima, as the metrics take it
    ml = np.array([X.centres[i], Y.centres[j]])
    ti, tj = int(X.index(truth[0])), int(Y.index(truth[1]))
    dctx = context_distance(context)
    scored = ~np.isnan(xy)
    near = (dctx < BINS[1]) & scored
    curve = []
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        m = (dctx >= lo) & (dctx < hi) & scored
        curve.append(float(xy[m].mean() - xy[near].mean()) if m.any() and near.any() else None)
    return {"ml_xy": ml.tolist(), "ml_to_truth": float(np.hypot(*(ml - truth[:2]))),
            "ml_to_context": float(np.min(np.hypot(context[:, 0] - ml[0], context[:, 1] - ml[1]))),
            "truth_to_context": float(np.min(np.hypot(context[:, 0] - truth[0], context[:, 1] - truth[1]))),
            "margin": float(xy[i, j] - xy[ti, tj]), "curve": curve}


def summarize(rows: list[dict[str, Any]], ks: list[int], max_far: float = MAX_FAR) -> dict[str, Any]:
    """Per context size (``ks[n]`` is row ``n``'s): the far-miss rate, the misses' median distance to the
    nearest context position, the mean margin, the mean per-bin curve, and whether it passes."""
    out: dict[str, Any] = {}
    for k in sorted(set(ks)):
        rs = [r for r, kk in zip(rows, ks, strict=True) if kk == k]
        far = np.array([r["ml_to_truth"] > FAR for r in rs])
        curve = []
        for b in range(len(BINS) - 1):
            v = [r["curve"][b] for r in rs if r["curve"][b] is not None]
            curve.append(float(np.mean(v)) if v else None)
        farthest = next((c for c in reversed(curve) if c is not None), None)
        misses = [r["ml_to_context"] for r, f in zip(rs, far, strict=True) if f]
        out[str(k)] = {"episodes": len(rs), "far_miss_rate": float(far.mean()),
                       "misses_median_to_context": float(np.median(misses)) if misses else None,
                       "margin_mean": float(np.mean([r["margin"] for r in rs])),
                       "curve": curve, "bins": [float(b) for b in BINS],
                       "passes": bool(far.mean() <= max_far and farthest is not None and farthest < 0)}
    return out
