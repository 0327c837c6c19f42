"""A pose prior p(pose | context) for the MAP rows of the generative localizers, and its fit on a train split.

The paper's generative search is maximum likelihood "without a prior on the camera pose". The MAP variants
(``gen_map``, ``gen_att_map``) add this prior's log-probability to the model's log-likelihood per candidate.
It is ``context_prior``'s kernel density (the target was recorded on the same walk as the context, so it
lies near some context pose): an equal-weight mixture of isotropic Gaussians in x, y (``sigma_xy``,
normalized units) and of von Mises kernels in yaw (``kappa_yaw``), each mixed with a uniform ``floor``. It
is evaluated in closed form at any candidate, so it serves the coarse, refined and full searches alike, as
the probability of the grid cell around the candidate (density times cell area).

The x, y and yaw searches (``benchmark.search``) each vary their own coordinates with the others fixed, so
adding ``log p(x, y) + log p(yaw)`` to every candidate adds the right term to each map and a constant, which
normalization removes, to the other.

:func:`fit_prior` chooses the four numbers by maximizing the mean log-probability of the true target cell over
episodes of a *train* split (never the test split): ``perf/fit_pose_prior.py`` runs it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from benchmark.grids import YAW, X, Y
from mcloc.values import is_context_size

from .per_k import at_k

XY_CELL = X.width * Y.width           # area of one x, y cell (normalized units squared)
YAW_CELL = np.radians(YAW.width)      # width of one yaw cell (radians)


@dataclass(frozen=True)
class PosePrior:
    sigma_xy: float
    kappa_yaw: float
    floor_xy: float
    floor_yaw: float

    def __post_init__(self) -> None:
        for name, v in asdict(self).items():
            if not (isinstance(v, int | float) and np.isfinite(v)):
                raise ValueError(f"pose prior: {name} must be a finite number, got {v!r}")
        if self.sigma_xy <= 0 or self.kappa_yaw <= 0:
            raise ValueError("pose prior: sigma_xy and kappa_yaw must be > 0")
        if not (0 < self.floor_xy < 1 and 0 < self.floor_yaw < 1):
            raise ValueError("pose prior: floor_xy and floor_yaw must be in (0, 1)")

    def log_xy(self, context: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """log p of the x, y cell at candidates ``xy`` (B, M, 2) given context poses (B, k, >=2): (B, M)."""
        d2 = ((xy[:, :, None, :2] - context[:, None, :, :2]) ** 2).sum(-1)          # (B, M, k)
        s2 = self.sigma_xy ** 2
        log_k = -d2 / (2 * s2) + np.log(XY_CELL / (2 * np.pi * s2))
        mix = _logmeanexp(log_k, -1)
        return _logaddexp_weighted(mix, self.floor_xy, X.n * Y.n)

    def log_yaw(self, context: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """log p of the yaw cell at candidate yaws ``yaw`` (B, M) in degrees given context poses (B, k, 5)."""
        c = np.cos(np.radians(yaw[:, :, None] - context[:, None, :, 3]))            # (B, M, k)
        log_norm = np.log(2 * np.pi * float(np.i0(self.kappa_yaw)))   # von Mises: exp(kappa cos) / (2 pi I0)
        mix = _logmeanexp(self.kappa_yaw * c - log_norm + np.log(YAW_CELL), -1)
        return _logaddexp_weighted(mix, self.floor_yaw, YAW.n)

    def log_prob(self, context: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """``log p(x, y) + log p(yaw)`` at candidate poses (B, M, 5): what a MAP search adds to each score."""
        return self.log_xy(context, poses[..., :2]) + self.log_yaw(context, poses[..., 3])


def best_log_xy(prior: PosePrior, context: np.ndarray) -> np.ndarray:
    """The largest x, y log-prior over the grid's cell centres, per episode (B,), given context poses (B, k, >=2)."""
    gx, gy = np.meshgrid(X.centres, Y.centres, indexing="ij")
    cells = np.stack([gx.ravel(), gy.ravel()], -1)
    return np.array([prior.log_xy(c[None], cells[None]).max() for c in context])


def prune(prior: PosePrior, context: np.ndarray, poses: np.ndarray, best_xy: np.ndarray, nats: float
          ) -> tuple[np.ndarray, np.ndarray]:
    """A pruned MAP search's plan for candidate poses (B, M, 5): ``keep`` (B, M), the candidates whose x, y
    log-prior is within ``nats`` of the episode's best cell's (``best_xy``, :func:`best_log_xy`), which the model
    scores; and for every candidate its stand-in (B, M, 5), the same pose with x, y at the nearest cell of the
    lattice of every :data:`STAND_IN_STRIDE`-th cell, whose likelihood a candidate not kept takes. Each candidate's plan
    depends on itself and its episode's context alone (not on the other candidates of a call)."""
    keep = prior.log_xy(context, poses[..., :2]) >= best_xy[:, None] - nats
    stand_in = np.array(poses, dtype=np.float64, copy=True)
    for c, grid in ((0, X), (1, Y)):  # the lattice cell (every STAND_IN_STRIDE-th) nearest the candidate's cell
        i = grid.index(poses[..., c])
        stand_in[..., c] = grid.centres[np.minimum(i // STAND_IN_STRIDE * STAND_IN_STRIDE + STAND_IN_STRIDE // 2,
                                                   grid.n - 1)]
    return keep, stand_in


STAND_IN_STRIDE = 4
"""A pruned candidate's stand-in lies on the lattice of every fourth cell along each axis (at most 2 cells away,
at most 625 distinct stand-ins per search): near enough to share its likelihood, far enough apart to be few."""


def _logmeanexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = a.max(axis, keepdims=True)
    return np.squeeze(m, axis) + np.log(np.exp(a - m).mean(axis))


def _logaddexp_weighted(log_mix: np.ndarray, floor: float, cells: int) -> np.ndarray:
    """log((1 - floor) * exp(log_mix) + floor / cells)."""
    return np.logaddexp(np.log1p(-floor) + log_mix, np.log(floor / cells))


FIELDS = ("sigma_xy", "kappa_yaw", "floor_xy", "floor_yaw")


def prior_at(table: dict[str, dict[str, float]], k: int) -> PosePrior:
    """The prior for ``k`` context images from a table fitted per context size ({"5": {field: value}, ...}):
    each field by :func:`baselines.per_k.at_k`. Raises ValueError for a malformed table."""
    if not isinstance(table, dict) or not table or not all(
            is_context_size(kk) and isinstance(v, dict) and set(v) == set(FIELDS)
            for kk, v in table.items()):
        raise ValueError(f"pose prior: a table {{k: {{{', '.join(FIELDS)}}}}} per context size, got {table!r}")
    for v in table.values():
        PosePrior(**v)                                        # each entry checked
    return PosePrior(**{f: at_k({kk: v[f] for kk, v in table.items()}, k) for f in FIELDS})


SIGMAS = np.geomspace(0.01, 0.6, 41)
KAPPAS = np.geomspace(0.05, 30.0, 40)
FLOORS = np.geomspace(1e-4, 0.9, 40)


def fit_prior(groups: list[tuple[np.ndarray, np.ndarray]]) -> tuple[PosePrior, dict[str, float]]:
    """The prior that maximizes the mean over ``groups`` of each group's mean log-probability of its episodes'
    true cells: a group is context poses (N, k, 5) and targets (N, 5), e.g. one context size. The grids are
    :data:`SIGMAS`, :data:`KAPPAS` and :data:`FLOORS`; x, y and yaw are fitted apart (they are separate factors).
    Also returns the fitted objective."""
    def mean_xy(s: float, f: float) -> float:
        return float(np.mean([np.mean(PosePrior(s, 1.0, f, 0.5).log_xy(c, t[:, None, :2])) for c, t in groups]))

    def mean_yaw(kap: float, f: float) -> float:
        return float(np.mean([np.mean(PosePrior(1.0, kap, 0.5, f).log_yaw(c, t[:, None, 3])) for c, t in groups]))

    bx = max((mean_xy(s, f), s, f) for s in SIGMAS for f in FLOORS)
    by = max((mean_yaw(k, f), k, f) for k in KAPPAS for f in FLOORS)
    prior = PosePrior(sigma_xy=float(bx[1]), kappa_yaw=float(by[1]), floor_xy=float(bx[2]), floor_yaw=float(by[2]))
    return prior, {"xy_logp": bx[0], "yaw_logp": by[0]}
