"""Scoring beliefs against the truth, per episode, and aggregating with bootstrap confidence intervals.

Conventions (docs/benchmark.md): the maximum-likelihood estimate of a component is the centre of its most
probable cell; errors are measured from there to the centre of the cell holding the truth (the grid's
resolution is the metric's resolution, so a perfect belief scores exactly 0). Truth outside a linear grid
counts in its edge cell. Yaw errors wrap. MSE x,y is the squared Euclidean distance in normalized units; MSE
yaw is in radians squared; RMSE yaw is reported in degrees.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from .belief import PoseBelief
from .grids import GRIDS, PITCH, YAW, X, Y, Z, wrap_degrees

POS_RECALL_BLOCKS = (1.0, 2.0, 5.0)
YAW_RECALL_DEG = (5.0, 10.0, 20.0)


def _union_logsum(logp: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """(B,) log of the probability mass of each episode's map (B, ...) in the union of its cells, given as
    flat indices (B, n) into one map (repeats count once)."""
    b, size = logp.shape[0], int(np.prod(logp.shape[1:]))
    codes = np.sort((np.arange(b)[:, None] * size + cells.reshape(b, -1)).ravel())
    codes = codes[np.r_[True, codes[1:] != codes[:-1]]]  # the union: each cell once
    rows = codes // size
    v = logp.reshape(-1)[codes]
    starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
    m = np.maximum.reduceat(v, starts)
    safe = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return safe + np.log(np.add.reduceat(np.exp(v - safe[rows]), starts))


def _context_mass_xy(logp: np.ndarray, ctx: np.ndarray) -> np.ndarray:
    """(B,) log of the probability mass in the union of the 3x3 cells around each context x, y."""
    d = np.arange(-1, 2)
    i = np.clip(X.index(ctx[..., 0])[:, :, None, None] + d[:, None], 0, X.n - 1)  # (B, k, 3, 1)
    j = np.clip(Y.index(ctx[..., 1])[:, :, None, None] + d, 0, Y.n - 1)           # (B, k, 1, 3)
    return _union_logsum(logp, i * Y.n + j)


def _context_mass_yaw(logp: np.ndarray, ctx_yaw: np.ndarray) -> np.ndarray:
    """(B,) log of the probability mass in the 3 yaw cells around each context yaw (wrapping)."""
    return _union_logsum(logp, (YAW.index(ctx_yaw)[:, :, None] + np.arange(-1, 2)) % YAW.n)


LOGP_FLOOR = -1000.0
"""Per-episode log-probabilities (and context masses) below this, -inf included, count as this value: a
results file stays strict JSON and an aggregate finite; each aggregate says how many episodes were floored.
No nonzero float64 probability has a log below about -745, so only maps that rule a cell out are floored."""
RECALL_TOL = 1e-9
"""Errors are whole numbers of cells; a recall threshold counts an error within this (blocks or degrees) of
it as inside, so an error of exactly 5 cells of 0.4 blocks is <= 2 blocks however the float rounds."""


def _floored(v: np.ndarray) -> np.ndarray:
    return np.maximum(np.asarray(v, dtype=np.float64), LOGP_FLOOR)


def estimate_cells(belief_map: np.ndarray, comp: str) -> np.ndarray:
    """The ML cell of each episode's map: (B, 2) x, y cells for ``xy`` (B, 100, 100), else (B,).

    Ties (cells of exactly equal maximal probability) go to the tied cell nearest the grid's centre
    (x, y: Euclidean in cells; z, pitch: along the axis); for yaw to the tied cell nearest the tied cells'
    circular mean, or nearest 0 degrees when that mean is undefined (e.g. a flat map). Remaining ties: the
    lowest index."""
    lp = np.asarray(belief_map, dtype=np.float64)
    b = lp.shape[0]
    flat = lp.reshape(b, -1)
    tied = flat == flat.max(axis=1, keepdims=True)
    cell = tied.argmax(axis=1)  # the only tied cell, where there is one
    multi = np.flatnonzero(np.count_nonzero(tied, axis=1) > 1)
    if multi.size:
        cell[multi] = _tie_break(tied[multi], comp)
    return np.stack(np.divmod(cell, Y.n), axis=1) if comp == "xy" else cell


@functools.lru_cache(maxsize=1)
def _xy_order() -> tuple[np.ndarray, np.ndarray]:
    """The x, y cells' distance to the grid's centre (squared, in cells; exact in float64) and the flat cells
    in the order of the tie rule: nearest the centre first, then by index."""
    ci, cj = np.divmod(np.arange(X.n * Y.n), Y.n)
    cost = (ci - (X.n - 1) / 2) ** 2 + (cj - (Y.n - 1) / 2) ** 2
    return cost, np.argsort(cost, kind="stable")


def _tie_break(tied: np.ndarray, comp: str) -> np.ndarray:
    """The flat cell that the tie rule of :func:`estimate_cells` picks in each row of ``tied`` (B, cells)."""
    if comp == "xy":
        cost, order = _xy_order()
        near = tied[:, order[:256]]  # the 256 cells nearest the centre settle most ties (a flat map's at once)
        cell = order[near.argmax(axis=1)]
        far = np.flatnonzero(~near.any(axis=1))
        if far.size:
            cell[far] = np.argmin(np.where(tied[far], cost, np.inf), axis=1)
        return cell
    grid = GRIDS[comp]
    if comp == "yaw":
        ang = np.radians(grid.centres)
        s, c = (tied * np.sin(ang)).sum(1), (tied * np.cos(ang)).sum(1)
        mean = np.where(np.hypot(s, c) > 1e-9 * tied.sum(1), np.degrees(np.arctan2(s, c)), 0.0)
        cost = np.abs(wrap_degrees(grid.centres[None] - mean[:, None]))
    else:
        cost = np.broadcast_to(np.abs(np.arange(grid.n) - (grid.n - 1) / 2), tied.shape)
    return np.argmin(np.where(tied, cost, np.inf), axis=1)


def score_batch(belief: PoseBelief, truth: np.ndarray, context: np.ndarray, position_scale: float) -> list[dict[str, Any]]:
    """Metrics of each episode of a batch: ``belief`` of batch B, ``truth`` (B, 5), ``context`` poses (B, k, 5),
    all in the episode frame; ``position_scale`` blocks per unit of that frame."""
    truth = np.asarray(truth, dtype=np.float64)
    context = np.asarray(context, dtype=np.float64)
    b = truth.shape[0]
    rows = np.arange(b)
    cols: dict[str, list[Any]] = {}
    if belief.xy is not None:
        lp = np.asarray(belief.xy, dtype=np.float64)
        ij = estimate_cells(lp, "xy")
        i, j = ij[:, 0], ij[:, 1]
        ti, tj = X.index(truth[:, 0]), Y.index(truth[:, 1])
        d2 = (i - ti) ** 2 + (j - tj) ** 2          # exact: whole cells (both grids have the same width)
        cols["xy_est"] = np.stack([X.centres[i], Y.centres[j]], axis=1).tolist()
        cols["xy_sqerr"] = (d2 * X.width**2).tolist()
        cols["pos_err_blocks"] = (np.sqrt(d2) * (X.width * position_scale)).tolist()
        cols["xy_logp_true"] = _floored(lp[rows, ti, tj]).tolist()
        cols["xy_ctx_logmass"] = _floored(_context_mass_xy(lp, context)).tolist()
        cols["xy_truth_outside"] = (~(X.inside(truth[:, 0]) & Y.inside(truth[:, 1]))).tolist()
    if belief.yaw is not None:
        lp = np.asarray(belief.yaw, dtype=np.float64)
        k = estimate_cells(lp, "yaw")
        tk = YAW.index(truth[:, 3])
        err = ((k - tk + YAW.n // 2) % YAW.n - YAW.n // 2) * YAW.width   # whole cells, wrapped
        cols["yaw_est"] = YAW.centres[k].tolist()
        cols["yaw_err_deg"] = np.abs(err).tolist()
        cols["yaw_sqerr_rad2"] = (np.radians(err) ** 2).tolist()
        cols["yaw_logp_true"] = _floored(lp[rows, tk]).tolist()
        cols["yaw_ctx_logmass"] = _floored(_context_mass_yaw(lp, context[:, :, 3])).tolist()
    for comp, grid, col, scale in (("z", Z, 2, position_scale), ("pitch", PITCH, 4, 1.0)):
        m = getattr(belief, comp)
        if m is None:
            continue
        lp = np.asarray(m, dtype=np.float64)
        k = estimate_cells(lp, comp)
        tk = grid.index(truth[:, col])
        cols[f"{comp}_est"] = grid.centres[k].tolist()
        cols[f"{comp}_abs_err"] = (np.abs(k - tk) * (grid.width * scale)).tolist()
        cols[f"{comp}_logp_true"] = _floored(lp[rows, tk]).tolist()
    return [{name: v[n] for name, v in cols.items()} for n in range(b)]


def score_episode(belief: PoseBelief, truth: np.ndarray, context: np.ndarray, position_scale: float) -> dict[str, Any]:
    """Metrics of one episode: ``belief`` of batch 1, ``truth`` (5,), ``context`` poses (k, 5)."""
    return score_batch(belief, np.asarray(truth)[None], np.asarray(context)[None], position_scale)[0]


@dataclass(frozen=True)
class Metric:
    """An aggregate metric: the per-episode field it reads, its statistic, its meaning and direction."""

    field: str
    statistic: str            # mean, median, rmse_deg, le:<threshold>
    description: str
    higher_is_better: bool


_LOGP_FIELDS = ("xy_logp_true", "yaw_logp_true", "xy_ctx_logmass", "yaw_ctx_logmass", "z_logp_true", "pitch_logp_true")

METRICS: dict[str, Metric] = {
    "xy_mse": Metric("xy_sqerr", "mean", "MSE of the ML x,y estimate (normalized units squared)", False),
    "yaw_mse_rad2": Metric("yaw_sqerr_rad2", "mean", "MSE of the ML yaw estimate (radians squared)", False),
    "yaw_rmse_deg": Metric("yaw_sqerr_rad2", "rmse_deg", "RMSE of the ML yaw estimate (degrees)", False),
    "xy_logp": Metric("xy_logp_true", "mean", "log-probability of the true x,y cell", True),
    "yaw_logp": Metric("yaw_logp_true", "mean", "log-probability of the true yaw cell", True),
    "xy_ctx_logmass": Metric("xy_ctx_logmass", "mean",
                             "log-probability mass in the 3x3 x,y cells around the context poses", True),
    "yaw_ctx_logmass": Metric("yaw_ctx_logmass", "mean",
                              "log-probability mass in the 3 yaw cells around the context yaws", True),
    "pos_err_median_blocks": Metric("pos_err_blocks", "median", "median x,y error (blocks)", False),
    "yaw_err_median_deg": Metric("yaw_err_deg", "median", "median yaw error (degrees)", False),
    **{f"recall_pos_{t:g}b": Metric("pos_err_blocks", f"le:{t}", f"fraction with x,y error <= {t:g} blocks", True)
       for t in POS_RECALL_BLOCKS},
    **{f"recall_yaw_{t:g}deg": Metric("yaw_err_deg", f"le:{t}", f"fraction with yaw error <= {t:g} degrees", True)
       for t in YAW_RECALL_DEG},
    "z_mae_blocks": Metric("z_abs_err", "mean", "mean absolute z error (blocks)", False),
    "z_logp": Metric("z_logp_true", "mean", "log-probability of the true z cell", True),
    "pitch_mae_deg": Metric("pitch_abs_err", "mean", "mean absolute pitch error (degrees)", False),
    "pitch_logp": Metric("pitch_logp_true", "mean", "log-probability of the true pitch cell", True),
}
PAPER_METRICS = ("xy_mse", "yaw_mse_rad2", "xy_logp", "yaw_logp", "xy_ctx_logmass")


def _stat(kind: str) -> Any:
    """The statistic, vectorized along the last axis (episodes)."""
    if kind == "mean":
        return lambda a: np.mean(a, axis=-1)
    if kind == "median":
        return lambda a: np.median(a, axis=-1)
    if kind == "rmse_deg":
        return lambda a: np.degrees(np.sqrt(np.mean(a, axis=-1)))
    if kind.startswith("le:"):
        t = float(kind[3:]) + RECALL_TOL
        return lambda a: np.mean(a <= t, axis=-1)
    raise ValueError(kind)


class Resamples:
    """One set of bootstrap resamples of n episodes (fixed seed), shared by every metric of an aggregate.

    Mean-like statistics (means, recalls, RMSE) are computed from the resample counts with one matrix
    product; medians gather the resampled values."""

    def __init__(self, n: int, n_boot: int = 1000, seed: int = 0):
        self.idx = np.random.default_rng(seed).integers(0, n, size=(n_boot, n))
        rows = np.repeat(np.arange(n_boot) * n, n)
        self.counts = np.bincount(rows + self.idx.ravel(), minlength=n_boot * n).reshape(n_boot, n).astype(np.float64)
        self.n = n

    def ci(self, values: np.ndarray, kind: str) -> tuple[float, float]:
        v = np.asarray(values, dtype=np.float64)
        if kind == "median":
            stats = np.median(v[self.idx], axis=1)
        elif kind.startswith("le:"):
            stats = self.counts @ (v <= float(kind[3:]) + RECALL_TOL).astype(np.float64) / self.n
        else:
            with np.errstate(invalid="ignore"):
                stats = self.counts @ v / self.n
            if kind == "rmse_deg":
                stats = np.degrees(np.sqrt(stats))
        lo, hi = np.percentile(stats, [2.5, 97.5])
        return float(lo), float(hi)


@functools.lru_cache(maxsize=4)
def resamples(n: int, n_boot: int = 1000, seed: int = 0) -> Resamples:
    """The shared resamples of n episodes (context sizes with as many episodes share them)."""
    return Resamples(n, n_boot, seed)


def aggregate(records: list[dict[str, Any]], n_boot: int = 1000, seed: int = 0) -> dict[str, Any]:
    """Aggregate metrics over episodes with 95% bootstrap CIs (the same resamples for every metric);
    metrics of absent components are left out."""
    out: dict[str, Any] = {"episodes": len(records)}
    res = resamples(len(records), n_boot, seed) if records else None
    for name, m in METRICS.items():
        vals = np.array([r[m.field] for r in records if m.field in r], dtype=np.float64)
        if vals.size == 0 or vals.size < len(records) or res is None:
            continue
        out[name] = {"value": float(_stat(m.statistic)(vals)), "ci95": list(res.ci(vals, m.statistic))}
        if m.field in _LOGP_FIELDS:
            out[name]["floored"] = int(np.count_nonzero(vals <= LOGP_FLOOR))
    if records and "xy_truth_outside" in records[0]:
        out["xy_truth_outside_grid"] = int(sum(r["xy_truth_outside"] for r in records))
    return out
