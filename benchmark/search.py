"""Grid search that turns a generative localizer's likelihoods into pose beliefs, as the paper does.

The x, y search: every x, y cell centre is a candidate, with z, yaw and pitch fixed at the target's truth;
the yaw search: every yaw cell centre, with x, y, z and pitch at the truth. The log-likelihoods, under a flat
prior over the grid, are normalized into log-probability maps. z and pitch are not searched (absent).
Each search gets only its own conditioning (the truth with the searched components left out, NaN) and its
own ``encode`` call, so nothing of one search's conditioning reaches the other.

``mode="full"`` scores all 10,000 + 360 candidates. ``mode="coarse"`` scores the centres of 4 x 4-cell blocks (625)
and of 10-degree yaw blocks (36), then scores every cell of the :data:`COARSE_REFINE` best x, y blocks (16 cells each) and of
the 4 best yaw blocks; cells not refined take their block's score. ``mode="refined"`` (the default) scores one cell
per block (every fourth x, y cell along each axis, every tenth yaw cell), interpolates them linearly to every cell
(extrapolating linearly at the x, y grid's edges), then scores whole blocks in rounds: first the most probable, a
lattice of probes and those around the most likely cell; where the probes show a surface too rough for that
lattice, every second cell (:data:`REFINE_HALF`), the interpolation then starting from those; then the most
probable blocks until the estimated error of each episode's normalizer is at most :data:`REFINE_NATS`, and every
block next to a scored one whose interpolation errors are large (:data:`REFINE_CELL_NATS`,
:data:`REFINE_FLOOD_NATS`), so that rough regions are scored to their end, and every block bordering cells the
plugin rules out (-inf); each episode's candidates depend on its own scores alone. A :class:`SearchPlan` names
the mode and how many candidates go to the plugin per episode at a time (its ``chunk``); :data:`SEARCHES` maps
each mode to its two searches. The harness feeds the candidates (:func:`search_scores`) in the plugin's thread,
built chunk by chunk from the conditioning, and assembles the maps (:meth:`SearchScores.belief`) in its worker
process.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .api import DEFAULT_MAX_CANDIDATES, GenerativeLocalizer
from .belief import BeliefError, PoseBelief
from .episodes import EpisodeBatch
from .grids import YAW, X, Y

XY_BLOCK = 4
YAW_BLOCK = 10
DEFAULT_MODE = "refined"
COARSE_REFINE = 16  # x, y blocks the coarse search scores cell by cell
MAX_CALL_TIMEOUT = 7 * 24 * 3600  # seconds: longer limits overflow the wait's timer and mean no limit at all


@dataclass(frozen=True)
class SearchPlan:
    """How a generative run searches, passed whole from the CLI to the search: ``mode`` (one of :data:`MODES`),
    candidates per episode per ``log_likelihood`` call (``chunk``; None: what the plugin's ``max_candidates``
    allows), seconds one batch's search may take (``call_timeout``; None: no limit) and BLAS/OpenMP threads per
    search process (``threads``; 0: the libraries' default)."""

    mode: str = DEFAULT_MODE
    chunk: int | None = None
    call_timeout: float | None = None
    threads: int = 1

    def problem(self) -> str | None:
        """What is wrong with the plan, as the CLI's options name it (None: nothing)."""
        if self.mode not in MODES:
            return f"--search must be one of {', '.join(MODES)}, got {self.mode!r}"
        if self.chunk is not None and self.chunk < 1:
            return f"the search's chunk must be >= 1, got {self.chunk}"
        if self.call_timeout is not None and not (0 < self.call_timeout <= MAX_CALL_TIMEOUT):
            return (f"--call-timeout must be a positive number of seconds, at most {MAX_CALL_TIMEOUT} (a week), "
                    f"got {self.call_timeout}")
        if self.threads < 0:
            return f"the search's threads must be >= 0 (0: the libraries' default), got {self.threads}"
        return None

    def chunk_for(self, model: GenerativeLocalizer, batch_size: int) -> int:
        """Candidates per episode per call: ``chunk`` if given, else what the plugin's ``max_candidates`` allows."""
        if self.chunk is not None:
            return self.chunk
        return max(1, int(getattr(model, "max_candidates", DEFAULT_MAX_CANDIDATES)) // max(batch_size, 1))


def plan_of(plan: SearchPlan | str) -> SearchPlan:
    """``plan``, or the plan of a bare mode name; an unknown mode is a ValueError."""
    plan = SearchPlan(plan) if isinstance(plan, str) else plan
    if (why := plan.problem()) is not None:
        raise ValueError(why)
    return plan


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
        if self.xy_cells is None:  # every cell scored or interpolated (full, refined)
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


def _xy_full(model: GenerativeLocalizer, state: Any, batch: EpisodeBatch, cond: np.ndarray, chunk: int,
             stats: SearchStats) -> tuple[np.ndarray, None, None]:
    gx, gy = np.meshgrid(X.centres, Y.centres, indexing="ij")
    return _score(model, state, batch, chunk, stats, cond, x=gx.ravel(), y=gy.ravel()), None, None


def _xy_refined(model: GenerativeLocalizer, state: Any, batch: EpisodeBatch, cond: np.ndarray, chunk: int,
                stats: SearchStats) -> tuple[np.ndarray, None, None]:
    def cells(flat: np.ndarray) -> np.ndarray:
        i, j = np.divmod(flat, Y.n)
        return _score(model, state, batch, chunk, stats, cond, x=X.centres[i], y=Y.centres[j])
    return _refine(cells, _Layout.of(X.n, XY_BLOCK, True), batch.size, REFINE_FIRST["xy"]), None, None


def _xy_coarse(model: GenerativeLocalizer, state: Any, batch: EpisodeBatch, cond: np.ndarray, chunk: int,
               stats: SearchStats) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    b, nb = batch.size, X.n // XY_BLOCK
    bc = X.lo + (np.arange(nb) + 0.5) * XY_BLOCK * X.width
    gx, gy = np.meshgrid(bc, bc, indexing="ij")
    coarse = _score(model, state, batch, chunk, stats, cond, x=gx.ravel(), y=gy.ravel())
    best = np.argsort(-coarse, axis=1, kind="stable")[:, :COARSE_REFINE]  # (B, refine) block indices
    bi, bj = np.divmod(best, nb)
    da, dc = np.repeat(np.arange(XY_BLOCK), XY_BLOCK), np.tile(np.arange(XY_BLOCK), XY_BLOCK)
    ci = (bi[:, :, None] * XY_BLOCK + da).reshape(b, -1)  # every cell of each refined block
    cj = (bj[:, :, None] * XY_BLOCK + dc).reshape(b, -1)
    fine = _score(model, state, batch, chunk, stats, cond, x=X.centres[ci], y=Y.centres[cj])
    return coarse, ci * Y.n + cj, fine


def _yaw_full(model: GenerativeLocalizer, state: Any, batch: EpisodeBatch, cond: np.ndarray, chunk: int,
              stats: SearchStats) -> tuple[np.ndarray, None, None]:
    return _score(model, state, batch, chunk, stats, cond, yaw=YAW.centres), None, None


def _yaw_refined(model: GenerativeLocalizer, state: Any, batch: EpisodeBatch, cond: np.ndarray, chunk: int,
                 stats: SearchStats) -> tuple[np.ndarray, None, None]:
    def cells(flat: np.ndarray) -> np.ndarray:
        return _score(model, state, batch, chunk, stats, cond, yaw=YAW.centres[flat])
    return _refine(cells, _Layout.of(YAW.n, YAW_BLOCK, False), batch.size, REFINE_FIRST["yaw"]), None, None


def _yaw_coarse(model: GenerativeLocalizer, state: Any, batch: EpisodeBatch, cond: np.ndarray, chunk: int,
                stats: SearchStats) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ny = YAW.n // YAW_BLOCK
    ybc = YAW.lo + (np.arange(ny) + 0.5) * YAW_BLOCK * YAW.width
    ycoarse = _score(model, state, batch, chunk, stats, cond, yaw=ybc)
    ybest = np.argsort(-ycoarse, axis=1, kind="stable")[:, :4]
    yi = (ybest[:, :, None] * YAW_BLOCK + np.arange(YAW_BLOCK)).reshape(batch.size, -1)
    return ycoarse, yi, _score(model, state, batch, chunk, stats, cond, yaw=YAW.centres[yi])


Scores = tuple[np.ndarray, np.ndarray | None, np.ndarray | None]
"""One search's output: every cell's score (full, refined), or block scores with the cells refined and theirs
(coarse)."""

SEARCHES: dict[str, dict[str, Callable[..., Scores]]] = {
    "refined": {"xy": _xy_refined, "yaw": _yaw_refined},
    "full": {"xy": _xy_full, "yaw": _yaw_full},
    "coarse": {"xy": _xy_coarse, "yaw": _yaw_coarse},
}
"""Each search mode's x, y and yaw searches (:data:`DEFAULT_MODE` first)."""
MODES = tuple(SEARCHES)


def one_search(which: str, model: GenerativeLocalizer, batch: EpisodeBatch, inp: SearchInput,
               plan: SearchPlan | str = DEFAULT_MODE, stats: SearchStats | None = None) -> Scores:
    """One search (``which``: ``"xy"`` or ``"yaw"``) for a batch, with its own ``encode`` call and its own
    conditioning alone: full: every cell's score, x, y (B, 10000) or yaw (B, 360); coarse: block scores
    ((B, 625) or (B, 36)), the flat cells refined and their scores."""
    plan = plan_of(plan)
    stats = stats if stats is not None else SearchStats()
    state = _encode(model, batch, stats)
    return SEARCHES[plan.mode][which](model, state, batch, inp.cond, plan.chunk_for(model, batch.size), stats)


def search_scores_of(mode: str, xy: Scores, yaw: Scores) -> SearchScores:
    """A batch's :class:`SearchScores` from what its x, y and yaw searches (:func:`one_search`) returned."""
    return SearchScores(mode, xy[0], yaw[0], xy[1], xy[2], yaw[1], yaw[2])


def search_scores(model: GenerativeLocalizer, batch: EpisodeBatch, conditioning: Conditioning,
                  plan: SearchPlan | str = DEFAULT_MODE, stats: SearchStats | None = None) -> SearchScores:
    """Feed the search's candidates to ``model`` for a batch of episodes: the x, y search, then the yaw search,
    each with its own ``encode`` call and only its own conditioning."""
    plan = plan_of(plan)
    stats = stats if stats is not None else SearchStats()
    xy = one_search("xy", model, batch, conditioning("xy"), plan, stats)
    return search_scores_of(plan.mode, xy, one_search("yaw", model, batch, conditioning("yaw"), plan, stats))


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


def grid_search(model: GenerativeLocalizer, batch: EpisodeBatch, truth: np.ndarray,
                plan: SearchPlan | str = DEFAULT_MODE, stats: SearchStats | None = None) -> PoseBelief:
    """The x, y and yaw maps of a generative localizer for a batch of episodes with true poses (B, 5), all in
    one thread (the harness keeps the truth out of the plugin's frames instead)."""
    return search_scores(model, batch, conditioning_of(truth), plan, stats).belief()


# --- the refined search ------------------------------------------------------------------------------------

REFINE_NATS = 0.01
"""``mode="refined"`` stops when the estimated error of the map's normalizer is at most this many nats: the
mass of the cells not scored times ``expm1`` of the mean interpolation error seen in the cells scored (once
the blocks around the most likely cell are scored); docs/benchmark.md gives the measured error."""
REFINE_CELL_NATS = 0.5
"""...and every block next to a scored block whose largest interpolation error exceeds this, or whose mean exceeds
:data:`REFINE_FLOOD_NATS`, is scored: where the surface is too rough to interpolate, the search follows the
roughness until it ends, so that no cell (the truth may lie in any) keeps an estimate that may be this far off;
while the errors seen average more than :data:`REFINE_MEAN_NATS`, so is every block whose cells hold on average at
least :data:`REFINE_SHARE` of the uniform probability."""
REFINE_FLOOD_NATS = 0.075
REFINE_MEAN_NATS = 0.02
REFINE_SHARE = 0.1
REFINE_FIRST = {"xy": 16, "yaw": 4}  # blocks scored in the first round, the most probable first
REFINE_PROBE = 5
"""The first round also scores a lattice of probe blocks, every this many blocks along each axis (25 of the 625
x, y blocks, 7 of the 36 yaw ones), wherever the mass is: a rough surface far from the mass is found there."""
REFINE_HALF = 0.2
"""If at least this share of the probe blocks is rough (:func:`_rough` at :data:`REFINE_HALF_NATS`), the episode's
lattice is halved: every second cell along each axis is scored and the interpolation starts from those."""
REFINE_HALF_NATS = 0.025
"""A probe block's mean interpolation error above which it counts as rough for :data:`REFINE_HALF`: stricter than
:data:`REFINE_FLOOD_NATS`: a halved lattice costs a quarter of the cells once, and interpolates a rough surface
well enough that fewer blocks are flooded after it (docs/benchmark.md)."""
REFINE_ROUND = 32  # most blocks refined per episode per later round


def _interp_index(n_cells: int, stride: int, offset: int, circular: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each cell, two lattice points (the lattice: cells ``offset + i * stride``) and the weight of the second:
    linear interpolation from the lattice to every cell, wrapping around for a circular grid; beyond the ends of
    a grid that is not, linear extrapolation from the last two points (the weight outside [0, 1]), which keeps
    a slope there: held flat, a broad peak's flank left the edge cells up to 0.8 nats off."""
    m = n_cells // stride
    u = (np.arange(n_cells) - offset) / stride
    if circular:
        lo = np.floor(u).astype(int)
        return lo % m, (lo + 1) % m, u - lo
    lo = np.clip(np.floor(u).astype(int), 0, m - 2)
    return lo, lo + 1, u - lo


def _lerp(a: np.ndarray, b: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``a (1 - f) + b f`` (``f`` outside [0, 1] extrapolates). Where a point is -inf (a pose the plugin rules
    out), the estimate is the other point's alone, or -inf if both are: never NaN (0 * -inf) or +inf (-inf
    weighted negatively), and an unscored cell is not ruled out for its neighbour's sake."""
    with np.errstate(invalid="ignore"):
        out = a * (1 - f) + b * f
    bad = ~np.isfinite(out)  # a point is -inf: the other one's value (-inf too if both are)
    return np.where(bad, np.where(np.isfinite(a), a, b), out) if bad.any() else out


@dataclass(frozen=True)
class _Lattice:
    """Cells scored before any block (``points``, flat) and how the rest are interpolated from them."""

    points: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    f: np.ndarray
    line: np.ndarray  # the lattice's cells along one axis
    two_d: bool

    @classmethod
    def of(cls, n: int, stride: int, offset: int, two_d: bool) -> _Lattice:
        lo, hi, f = _interp_index(n, stride, offset, circular=not two_d)
        line = np.arange(offset, n, stride)
        points = (line[:, None] * n + line[None, :]).ravel() if two_d else line
        return cls(points, lo, hi, f, line, two_d)

    def interp(self, est: np.ndarray) -> np.ndarray:
        """``est`` (B, cells) read at the lattice points, interpolated to every cell; element by element (no
        BLAS), so that an episode's estimate does not depend on its batch."""
        lo, hi, f = self.lo, self.hi, self.f
        if not self.two_d:
            c = est[:, self.line]
            return _lerp(c[:, lo], c[:, hi], f)
        b, n = est.shape[0], self.f.size
        c = est.reshape(b, n, n)[:, self.line][:, :, self.line]                   # (B, m, m)
        rows = _lerp(c[:, lo, :], c[:, hi, :], f[:, None])                        # (B, cells, m)
        return _lerp(rows[:, :, lo], rows[:, :, hi], f).reshape(b, -1)


@dataclass(frozen=True)
class _Layout:
    """A grid's blocks: ``cells`` (n_blocks, cells per block) flat cell indices, ``block_of`` (n_cells,) each
    cell's block, ``nbrs`` (n_blocks, 8 or 2) each block's neighbours (edge blocks repeat themselves; yaw
    wraps), ``probes`` the probe blocks; ``lattices``: one cell per block (its cell ``block // 2`` along each
    axis), then every second cell (a halved lattice)."""

    cells: np.ndarray
    block_of: np.ndarray
    nbrs: np.ndarray
    probes: np.ndarray
    lattices: tuple[_Lattice, _Lattice]
    two_d: bool

    @classmethod
    def of(cls, n: int, block: int, two_d: bool) -> _Layout:
        nb = n // block
        line = np.arange(REFINE_PROBE // 2, nb, REFINE_PROBE)  # probe blocks along one axis, centred
        if not two_d:
            b = np.arange(nb)
            cells = np.arange(n).reshape(nb, block)
            nbrs = np.stack([(b - 1) % nb, (b + 1) % nb], 1)
            probes = line
        else:
            cells = np.arange(n * n).reshape(nb, block, nb, block).transpose(0, 2, 1, 3).reshape(nb * nb, -1)
            bi, bj = np.divmod(np.arange(nb * nb), nb)
            nbrs = np.stack([np.clip(bi + di, 0, nb - 1) * nb + np.clip(bj + dj, 0, nb - 1)
                             for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj], 1)
            probes = (line[:, None] * nb + line[None, :]).ravel()
        block_of = np.empty(cells.size, dtype=int)
        block_of[cells.ravel()] = np.repeat(np.arange(cells.shape[0]), cells.shape[1])
        lattices = (_Lattice.of(n, block, block // 2, two_d), _Lattice.of(n, block // 2, 0, two_d))
        return cls(cells, block_of, nbrs, probes, lattices, two_d)


def _block_mass(est: np.ndarray, lay: _Layout) -> np.ndarray:
    """Each block's share of one episode's estimated probability mass."""
    mass = np.exp(est - est.max())[lay.cells].sum(axis=1)
    return mass / mass.sum()


def _real(lay: _Layout) -> float:
    """A block's share of the mass above which it holds real mass: :data:`REFINE_SHARE` of the uniform share."""
    return REFINE_SHARE * lay.cells.shape[1] / lay.block_of.size


def _rough(mean_err: np.ndarray | float, max_err: np.ndarray | float, mean_nats: float = REFINE_MEAN_NATS
           ) -> np.ndarray | bool:
    """Whether interpolation errors like these are too large to leave a cell where the truth may lie unscored."""
    return (max_err > REFINE_CELL_NATS) | (mean_err > mean_nats)


def _rough_blocks(err: np.ndarray, mean_nats: float = REFINE_FLOOD_NATS) -> np.ndarray:
    """Which blocks' errors ``err`` (..., 2: mean and largest; NaN where not scored) are :func:`_rough` at
    ``mean_nats``: at :data:`REFINE_FLOOD_NATS`, those whose neighbours the search scores; at
    :data:`REFINE_HALF_NATS`, the probes whose share halves the lattice."""
    return _rough(np.nan_to_num(err[..., 0]), np.nan_to_num(err[..., 1]), mean_nats)


def _wall_blocks(est: np.ndarray, lay: _Layout) -> np.ndarray:
    """Which blocks border a ruled-out region (a -inf estimate beside a finite one, in the block or a neighbour):
    the interpolation there leans on one side alone (:func:`_lerp`), so they are scored."""
    c = est[lay.cells]
    neg = np.isneginf(c).any(1)
    if not neg.any():
        return neg
    fin = np.isfinite(c).any(1)
    return (neg & fin) | (neg & fin[lay.nbrs].any(1)) | (fin & neg[lay.nbrs].any(1))


def _picks(est: np.ndarray, refined: np.ndarray, lay: _Layout, err: np.ndarray, first: int) -> np.ndarray:
    """One episode's blocks to score next (at most :data:`REFINE_ROUND`; in the first round the ``first`` most
    probable, the probes and the blocks around the most likely cell, all at once): the unrefined blocks around
    the most likely cell, those next to a scored block whose errors ``err`` (n_blocks, 2: mean and largest
    |score - interpolation|; NaN where not scored) are :func:`_rough`, the most probable unrefined blocks, as
    many as leave the normalizer's estimated error (unscored mass times ``expm1`` of the mean error seen) at most
    :data:`REFINE_NATS`, and, while the errors seen are rough, those holding real mass."""
    mass = _block_mass(est, lay)
    open_ = np.flatnonzero(~refined)
    peak = lay.block_of[int(np.argmax(est))]
    near = [int(b) for b in (peak, *lay.nbrs[peak]) if not refined[b]]
    order = open_[np.argsort(-mass[open_], kind="stable")]
    wall = order[_wall_blocks(est, lay)[order]].tolist()
    if first:
        return np.array(list(dict.fromkeys([*order[:first].tolist(), *near, *lay.probes.tolist(), *wall])), dtype=int)
    n_cells = lay.cells.shape[1]
    mean_err = float(np.nansum(err[:, 0]) * n_cells / (refined.sum() * n_cells))  # blocks with NaN errors count
    max_err = float(np.nanmax(err[:, 1]))
    rough = refined & _rough_blocks(err)
    front = np.zeros_like(refined)
    front[lay.nbrs[rough].ravel()] = True
    front_ = order[front[order]].tolist()  # unrefined neighbours of rough blocks, the most probable first
    left = mass[order].sum() - np.cumsum(mass[order])  # unscored mass after taking the first i + 1
    factor = float(np.expm1(min(mean_err, 30.0)))
    need = int(np.searchsorted(-left * factor, -REFINE_NATS, side="left")) + 1 if mass[order].sum() * factor > REFINE_NATS else 0
    if _rough(mean_err, max_err):  # not to be trusted in cells that matter
        need = max(need, int(np.sum(mass[order] >= _real(lay))))
    return np.array(list(dict.fromkeys([*near, *wall, *front_, *order[:need].tolist()]))[:REFINE_ROUND], dtype=int)


def _score_lists(score: Callable[[np.ndarray], np.ndarray], lists: list[np.ndarray]) -> list[np.ndarray]:
    """Score each episode's flat cells in one call; an episode with fewer repeats its own first (ignored)."""
    n = max(len(c) for c in lists)
    flat = np.stack([np.resize(c, n) if len(c) else np.zeros(n, int) for c in lists])
    fine = score(flat)
    return [fine[e, :len(c)] for e, c in enumerate(lists)]


def _block_errors(true: np.ndarray, est: np.ndarray, lay: _Layout, blocks: np.ndarray) -> np.ndarray:
    """(len(blocks), 2): the mean and largest |score - estimate| over each block's cells (one episode)."""
    t, e = true[lay.cells[blocks]], est[lay.cells[blocks]]
    with np.errstate(invalid="ignore"):
        d = np.where(np.isneginf(t), 0.0, np.abs(t - e))  # a ruled-out cell holds no truth: its error is none
    return np.stack([d.mean(1), d.max(1)], 1)


def _refine(score: Callable[[np.ndarray], np.ndarray], lay: _Layout, b: int, first: int) -> np.ndarray:
    """Scores (B, cells) of a refined search for ``b`` episodes (``score(flat cells (B, M)) -> (B, M)``): one cell
    per block scored and interpolated to every cell; a first round of blocks scored cell by cell; where the
    probes are rough, every second cell scored and the interpolation redone from those (a halved lattice); then
    whole blocks in rounds, per episode, as :func:`_picks` asks, until it asks for none. Each episode's candidates
    depend on its own scores alone."""
    n_cells = lay.block_of.size
    known = np.zeros((b, n_cells), dtype=bool)
    true = np.zeros((b, n_cells))
    coarse = lay.lattices[0]
    true[:, coarse.points] = score(np.broadcast_to(coarse.points, (b, coarse.points.size)))
    known[:, coarse.points] = True
    est = np.where(known, true, coarse.interp(true))  # a scored cell's estimate is its score, always
    refined = np.zeros((b, lay.cells.shape[0]), dtype=bool)  # not derived from err: a -inf score leaves it NaN
    err = np.full((b, lay.cells.shape[0], 2), np.nan)  # each scored block's mean and largest |score - estimate|
    rnd = 0
    while True:
        picks = [_picks(est[e], refined[e], lay, err[e], first if rnd == 0 else 0) for e in range(b)]
        if not any(len(p) for p in picks):
            return est
        lists = [lay.cells[p].ravel() for p in picks]
        lists = [c[~known[e, c]] for e, c in enumerate(lists)]
        for e, f in enumerate(_score_lists(score, lists)):
            true[e, lists[e]], known[e, lists[e]] = f, True
            if len(picks[e]):
                err[e, picks[e]] = _block_errors(true[e], est[e], lay, picks[e])
                est[e, lists[e]] = f
                refined[e, picks[e]] = True
        if rnd == 0:
            _halve(score, lay, true, known, est, refined, err)
        rnd += 1


def _halve(score: Callable[[np.ndarray], np.ndarray], lay: _Layout, true: np.ndarray, known: np.ndarray,
           est: np.ndarray, refined: np.ndarray, err: np.ndarray) -> None:
    """After the first round: the episodes whose probe blocks are rough (at least :data:`REFINE_HALF` of them)
    score the halved lattice; their unscored cells are interpolated from it, and their scored blocks' errors are
    measured against that interpolation (in place)."""
    halve = _rough_blocks(err[:, lay.probes], REFINE_HALF_NATS).mean(1) >= REFINE_HALF
    if not halve.any():
        return
    eps = np.flatnonzero(halve)
    half = lay.lattices[1]
    lists = [half.points[~known[e, half.points]] if halve[e] else half.points[:0] for e in range(len(est))]
    for e, (c, f) in enumerate(zip(lists, _score_lists(score, lists), strict=True)):
        true[e, c], known[e, c] = f, True
    fine = half.interp(true[eps])
    for i, e in enumerate(eps):
        est[e] = np.where(known[e], true[e], fine[i])
        done = np.flatnonzero(refined[e])
        err[e, done] = _block_errors(true[e], fine[i], lay, done)
