"""The refined grid search against the full one, on likelihoods whose full maps are known."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from benchmark.api import GenerativeLocalizer
from benchmark.episodes import EpisodeBatch
from benchmark.grids import YAW, X, Y
from benchmark.search import (
    REFINE_CELL_NATS,
    REFINE_NATS,
    XY_BLOCK,
    YAW_BLOCK,
    SearchStats,
    _Layout,
    conditioning_of,
    grid_search,
    search_scores,
)


class _Bumps(GenerativeLocalizer):
    """A peak over a floor 12 nats below it, whose place, width and ripples come from each episode's target image
    (so each episode has its own map), on a slope: the sort of smooth, many-moded surface a learned model gives."""

    name = "bumps"
    default_config = {"width": 0.05, "ripple": 0.1}

    def encode(self, batch: EpisodeBatch) -> Any:
        m = batch.target_images.reshape(batch.size, -1)
        return np.stack([np.random.default_rng(int(v * 1e6)).uniform(-0.8, 0.8, 6) for v in m.mean(1)])

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        return self.surface(state[:, None, :], poses[..., 0], poses[..., 1], np.radians(poses[..., 3]))

    def surface(self, p: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """The log-likelihood at candidates x, y, yaw (radians) of episodes with parameters p (B, 1, 6)."""
        w, r = self.config["width"], self.config["ripple"]
        d2 = (x - p[..., 0]) ** 2 + (y - p[..., 1]) ** 2
        return (np.logaddexp(-d2 / (2 * w**2), -12.0) + r * np.sin(7 * x + 5 * p[..., 2]) * np.cos(6 * y)
                + 2 * p[..., 3] * x + 20 * np.cos(yaw - np.pi * p[..., 4]) + 3 * np.sin(3 * yaw))


def _batch(n: int) -> tuple[EpisodeBatch, np.ndarray]:
    rng = np.random.default_rng(0)
    imgs = rng.uniform(0, 1, (n, 5, 3, 8, 8)).astype(np.float32)
    ctx = np.zeros((n, 5, 5))
    truth = np.column_stack([rng.uniform(-0.9, 0.9, (n, 2)), np.zeros(n), rng.uniform(-180, 180, n), np.zeros(n)])
    return EpisodeBatch.of(imgs, ctx, imgs[:, 0], [f"k5-s{i}" for i in range(n)]), truth


# (width, ripple, cost): the rippled surface is rough enough (0.25 nats at most in its scored cells) that the search
# follows its roughness over most of the grid
# a broad peak (0.3) puts a steep flank of its log-likelihood at the grid's edges, where a lattice held flat left
# edge cells up to 0.83 nats off; extrapolated linearly, 0.14
@pytest.mark.parametrize(("width", "ripple", "cost"), [(0.02, 0.1, 0.3), (0.05, 0.1, 0.35), (0.05, 1.0, 0.8),
                                                      (0.3, 0.5, 0.4)])
def test_refined_maps_match_the_full_search_at_a_fraction_of_its_cost(width: float, ripple: float, cost: float) -> None:
    batch, truth = _batch(12)
    loc = _Bumps(config={"width": width, "ripple": ripple})
    full_stats, refined_stats = SearchStats(), SearchStats()
    full = grid_search(loc, batch, truth, "full", stats=full_stats)
    refined = grid_search(loc, batch, truth, "refined", stats=refined_stats)
    f_xy, r_xy = full.xy.reshape(12, -1), refined.xy.reshape(12, -1)
    assert (f_xy.argmax(1) == r_xy.argmax(1)).all()
    assert (full.yaw.argmax(1) == refined.yaw.argmax(1)).all()
    # the log-probability of every cell, where the truth may lie whatever the model thinks, is the full
    # search's to within the promised bounds: 0.05 nats on average over the cells, REFINE_CELL_NATS at most
    for f, r in ((f_xy, r_xy), (full.yaw, refined.yaw)):
        d = np.abs(f - r)
        assert d.mean(1).max() <= 0.05
        assert d.max() <= REFINE_CELL_NATS
        assert d[np.arange(len(f)), f.argmax(1)].max() <= 2 * REFINE_NATS  # the most likely cell is scored
    assert refined_stats.candidates < cost * full_stats.candidates  # rougher maps need more of the grid scored


def test_refined_holds_the_truths_bound_where_a_flat_rough_map_puts_little_mass() -> None:
    # a model that is nearly flat (2 nats from top to bottom) and rough at the block scale, as a weak learned
    # model is at k = 5: its truths may lie anywhere, also in the cells it finds least likely. Ordering blocks
    # by mass and bounding the normalizer alone left those cells 0.10 nats off on average (yaw)
    class FlatRough(_Bumps):
        name = "flat_rough"

        def surface(self, p: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
            d2 = (x - p[..., 0]) ** 2 + (y - p[..., 1]) ** 2
            return (2 * np.exp(-d2 / (2 * 0.3**2)) + 0.2 * np.sin(37 * x + 5 * p[..., 2]) * np.cos(41 * y)
                    + np.cos(yaw - np.pi * p[..., 4]) + 0.2 * np.sin(29 * yaw))

    batch, truth = _batch(6)
    full = grid_search(FlatRough(), batch, truth, "full")
    refined = grid_search(FlatRough(), batch, truth, "refined")
    for f, r in ((full.xy.reshape(6, -1), refined.xy.reshape(6, -1)), (full.yaw, refined.yaw)):
        least = f <= np.quantile(f, 0.25, axis=1, keepdims=True)  # the quarter of cells the model likes least
        assert (np.abs(f - r) * least).sum() / least.sum() <= 0.05


def test_refined_follows_a_rough_region_far_from_the_mass() -> None:
    # a sharp peak, and a patch of large ripples where the model puts almost no mass: the probes find the patch
    # and the search scores it to its end, so that a truth lying there keeps no interpolation error
    class RoughPatch(_Bumps):
        name = "rough_patch"

        def surface(self, p: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
            peak = np.logaddexp(-((x - p[..., 0]) ** 2 + (y - p[..., 1]) ** 2) / (2 * 0.03**2), -12.0)
            inside = (x + p[..., 0]) ** 2 + (y + p[..., 1]) ** 2 < 0.4**2  # around the peak's mirror image
            return (peak + inside * 1.5 * np.sin(37 * x + 5 * p[..., 2]) * np.cos(41 * y)
                    + 20 * np.cos(yaw - np.pi * p[..., 4]))

    batch, truth = _batch(6)
    full = grid_search(RoughPatch(), batch, truth, "full")
    refined = grid_search(RoughPatch(), batch, truth, "refined")
    d = np.abs(full.xy - refined.xy).reshape(6, -1)
    assert d.max() <= REFINE_CELL_NATS and d.mean(1).max() <= 0.05


def test_refined_keeps_impossible_cells_impossible_and_the_rest_within_the_bound() -> None:
    # a plugin may give -inf (a pose it rules out): here the last x cells and the first y cells, a disc, and a
    # yaw sector (none holding a truth, so that no search is ruled out whole). Interpolating or extrapolating
    # next to such a cell must not make it NaN or +inf (the check would blame the plugin), nor rule out a cell
    # the full search does not
    class Walled(_Bumps):
        name = "walled"

        def surface(self, p: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
            out = super().surface(p, x, y, yaw)
            wall = ((x > 0.95) | (y < -0.97) | ((x - 0.1) ** 2 + (y - 0.5) ** 2 < 0.2**2)
                    | (np.cos(yaw - np.radians(17)) > np.cos(np.radians(25))))
            return np.where(wall, -np.inf, out)

    batch, truth = _batch(6)
    loc = Walled(config={"width": 0.2, "ripple": 0.1})
    raw = {m: search_scores(loc, batch, conditioning_of(truth), m) for m in ("full", "refined")}
    for which, n, block in (("xy", X.n, XY_BLOCK), ("yaw", YAW.n, YAW_BLOCK)):
        f, r = getattr(raw["full"], which), getattr(raw["refined"], which)
        blocks = (f.reshape(6, n // block, block, -1, block if which == "xy" else 1) if which == "xy"
                  else f.reshape(6, n // block, block, 1, 1)).transpose(0, 1, 3, 2, 4)
        border = np.isneginf(blocks).any((3, 4)) & np.isfinite(blocks).any((3, 4))   # (6, blocks, blocks)
        assert border.any((1, 2)).all()                                                # walls in every episode
        cells = np.broadcast_to(border[:, :, :, None, None], blocks.shape).transpose(0, 1, 3, 2, 4).reshape(6, -1)
        assert np.array_equal(r[cells], f[cells])  # next to a wall the search scores, never interpolates
    full, refined = raw["full"].belief(), raw["refined"].belief()
    for f, r in ((full.xy.reshape(6, -1), refined.xy.reshape(6, -1)), (full.yaw, refined.yaw)):
        assert not np.isnan(r).any() and (r < np.inf).all()
        assert not (np.isneginf(r) & np.isfinite(f)).any()  # no cell ruled out that the full search keeps
        assert (f.argmax(1) == r.argmax(1)).all()
        ok = np.isfinite(f)
        err = np.abs(np.where(ok, f, 0) - np.where(ok, r, 0))   # where the full search rules out, both do
        assert err.max() <= REFINE_CELL_NATS
        assert (err.sum(1) / ok.sum(1)).max() <= 0.05


def test_the_lattice_estimate_is_never_nan_or_inf_beside_a_ruled_out_point() -> None:
    # interpolation weights of 0 and extrapolation weights below 0 meet -inf scores: 0 * -inf is NaN, -inf * -0.5
    # is +inf; the estimate leans on the possible point instead, and is -inf only between two ruled-out points
    for n, block, two_d in ((X.n, XY_BLOCK, True), (YAW.n, YAW_BLOCK, False)):
        for lat in _Layout.of(n, block, two_d).lattices:
            scores = np.zeros((1, lat.f.size ** 2 if two_d else lat.f.size))
            line = scores.reshape(lat.f.size, -1) if two_d else scores
            line[..., lat.line[::3]] = -np.inf  # every third lattice column (and its ends' neighbours) ruled out
            line[..., lat.line[-1]] = line[..., lat.line[0]] = -np.inf
            est = lat.interp(scores)
            assert not np.isnan(est).any() and not np.isposinf(est).any()
            ruled = np.isneginf(est.reshape(lat.f.size, -1) if two_d else est)
            between = np.isneginf(line[..., lat.line][..., lat.lo]) & np.isneginf(line[..., lat.line][..., lat.hi])
            assert np.array_equal(ruled.any(0) if two_d else ruled[0], between[0])


def test_an_episodes_refined_scores_do_not_depend_on_its_batch() -> None:
    # which cells are scored, and every estimate, come from the episode's own scores alone
    batch, truth = _batch(6)
    loc = _Bumps()
    together = search_scores(loc, batch, conditioning_of(truth), "refined")
    for i in (0, 3, 5):
        alone = search_scores(loc, batch.subset([i]), conditioning_of(truth[i:i + 1]), "refined")
        assert np.array_equal(alone.xy[0], together.xy[i]) and np.array_equal(alone.yaw[0], together.yaw[i])


def test_refined_scores_every_cell_of_a_map_too_rough_to_interpolate() -> None:
    # a likelihood with no smoothness at all: the search cannot trust its interpolation and scores (nearly) all
    class Rough(_Bumps):
        name = "rough"

        def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
            h = np.round(poses[..., 0] * 1e4) * 7919 + np.round(poses[..., 1] * 1e4) * 104729 + np.round(poses[..., 3])
            return np.sin(h) * 3.0

    batch, truth = _batch(2)
    stats = SearchStats()
    refined = grid_search(Rough(), batch, truth, "refined", stats=stats)
    full = grid_search(Rough(), batch, truth, "full")
    assert (full.xy.reshape(2, -1).argmax(1) == refined.xy.reshape(2, -1).argmax(1)).all()
    assert stats.candidates > 0.9 * 2 * (X.n * Y.n + YAW.n)
