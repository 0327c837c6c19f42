"""The MAP rows' pose prior: a normalized distribution over the grids, fitted back from targets drawn from it,
and the MAP plugins' scores are exactly the likelihood's plus the prior's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from baselines.pose_prior import KAPPAS, SIGMAS, PosePrior, fit_prior
from benchmark.api import LocalizerError
from benchmark.grids import YAW, X, Y


def _context(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    c = np.zeros((n, k, 5))
    c[..., :2] = rng.uniform(-0.5, 0.5, (n, k, 2))
    c[..., 3] = rng.uniform(-180, 180, (n, k))
    return c


def test_the_prior_sums_to_one_over_each_grid() -> None:
    ctx = _context(np.random.default_rng(0), 2, 5)
    p = PosePrior(0.05, 3.0, 0.02, 0.1)
    cx, cy = np.meshgrid(X.centres, Y.centres, indexing="ij")
    xy = np.broadcast_to(np.stack([cx.ravel(), cy.ravel()], -1), (2, cx.size, 2))
    assert np.exp(p.log_xy(ctx, xy)).sum(1) == pytest.approx([1.0, 1.0], abs=1e-6)   # kernels well inside
    yaw = np.broadcast_to(YAW.centres, (2, YAW.n))
    assert np.exp(p.log_yaw(ctx, yaw)).sum(1) == pytest.approx([1.0, 1.0], abs=1e-9)


def test_the_fit_recovers_the_kernel_the_targets_were_drawn_from() -> None:
    rng = np.random.default_rng(1)
    n, k, sigma, kappa = 6000, 5, float(SIGMAS[20]), float(KAPPAS[29])   # grid values, 10% from their neighbours
    ctx = _context(rng, n, k)
    pick = ctx[np.arange(n), rng.integers(0, k, n)]
    truth = np.zeros((n, 5))
    truth[:, :2] = pick[:, :2] + rng.normal(0, sigma, (n, 2))
    truth[:, 3] = (pick[:, 3] + np.degrees(rng.vonmises(0.0, kappa, n)) + 180) % 360 - 180
    prior, obj = fit_prior([(ctx, truth)])
    assert (prior.sigma_xy, prior.kappa_yaw) == (sigma, kappa)
    assert obj["xy_logp"] > PosePrior(sigma * 3, kappa, prior.floor_xy, 0.5).log_xy(ctx, truth[:, None, :2]).mean()


def test_a_map_plugin_scores_the_likelihood_plus_the_prior(train_data: Path, tmp_path: Path) -> None:
    from baselines.gqn.train import TrainConfig, train
    from benchmark.episodes import EpisodeSource
    from benchmark.harness import make_localizer

    run = tmp_path / "gen"
    train(TrainConfig(model="gen", preset="tiny", data=str(train_data), out=str(run), iterations=2, batch=2,
                      context=3, val_scenes=1, val_batches=1, precision="fp32"), progress=False)
    cfg = {"preset": "tiny", "precision": "fp32", "temperature": 2.0}
    ml = make_localizer("gen", cfg, "cpu", run / "last.pt")
    table = {"5": {"sigma_xy": 0.1, "kappa_yaw": 3.0, "floor_xy": 0.05, "floor_yaw": 0.2}}
    mp = make_localizer("gen_map", {**cfg, "prior": table, "prune_nats": None}, "cpu", run / "last.pt")
    src = EpisodeSource(train_data, split="train")
    specs = src.specs((5,))[:2]
    batch = src.batch(specs)
    cand = np.repeat(src.poses(specs)[:, -1:], 7, 1)
    cand[:, :, 0] = np.linspace(-0.6, 0.6, 7)
    cand[:, :, 3] = np.linspace(-170, 170, 7)
    prior = PosePrior(0.1, 3.0, 0.05, 0.2)
    got = mp.log_likelihood(mp.encode(batch), batch, cand) - ml.log_likelihood(ml.encode(batch), batch, cand)
    assert np.allclose(got, prior.log_prob(batch.context_poses, cand), rtol=0, atol=1e-9)
    with pytest.raises(LocalizerError, match="floor_xy and floor_yaw must be in"):
        make_localizer("gen_map", {**cfg, "prior": {"5": {**table["5"], "floor_xy": 1.5}}}, "cpu", run / "last.pt")
    for k in ("0", "\u00b2", "-5"):  # a context size is a positive integer in ASCII digits
        with pytest.raises(LocalizerError, match="a table"):
            make_localizer("gen_map", {**cfg, "prior": {k: table["5"]}}, "cpu", run / "last.pt")
        with pytest.raises(LocalizerError, match="'temperature' as a table"):
            make_localizer("gen_map", {**cfg, "temperature": {k: 2.0}, "prior": table}, "cpu", run / "last.pt")


def test_the_pruned_map_search_scores_what_its_prior_keeps_and_a_stand_in_elsewhere(train_data: Path,
                                                                                    tmp_path: Path) -> None:
    from baselines.gqn.train import TrainConfig, train
    from baselines.pose_prior import best_log_xy, prune
    from benchmark.checker import check_localizer
    from benchmark.episodes import EpisodeSource
    from benchmark.harness import make_localizer
    from benchmark.registry import resolve

    run = tmp_path / "gen"
    train(TrainConfig(model="gen", preset="tiny", data=str(train_data), out=str(run), iterations=2, batch=2,
                      context=3, val_scenes=1, val_batches=1, precision="fp32"), progress=False)
    table = {"5": {"sigma_xy": 0.05, "kappa_yaw": 3.0, "floor_xy": 0.01, "floor_yaw": 0.2}}
    cfg = {"preset": "tiny", "precision": "fp32", "temperature": 2.0, "prior": table, "prune_nats": None}
    full = make_localizer("gen_map", cfg, "cpu", run / "last.pt")
    pruned = make_localizer("gen_map", {**cfg, "prune_nats": {"5": 3.0}}, "cpu", run / "last.pt")
    src = EpisodeSource(train_data, split="train")
    specs = src.specs((5,))[:2]
    batch = src.batch(specs)
    gx, gy = np.meshgrid(np.linspace(-0.95, 0.95, 12), np.linspace(-0.95, 0.95, 12), indexing="ij")
    cand = np.repeat(src.poses(specs)[:, -1:], gx.size, 1)
    cand[:, :, 0], cand[:, :, 1] = gx.ravel(), gy.ravel()
    prior = PosePrior(**table["5"])
    keep, stand_in = prune(prior, batch.context_poses, cand, best_log_xy(prior, batch.context_poses), 3.0)
    assert 0 < keep.sum() < keep.size  # some candidates of each kind
    got = pruned.log_likelihood(pruned.encode(batch), batch, cand)
    want_kept = full.log_likelihood(full.encode(batch), batch, cand)
    assert np.allclose(got[keep], want_kept[keep], rtol=0, atol=1e-9)
    at_stand_in = full.log_likelihood(full.encode(batch), batch, stand_in) - prior.log_prob(batch.context_poses, stand_in)
    own = prior.log_prob(batch.context_poses, cand)
    assert np.allclose(got[~keep], (at_stand_in + own)[~keep], rtol=0, atol=1e-9)
    # the model scored the kept candidates and each distinct stand-in once, no more
    stand_ins = sum(len({tuple(p) for p in stand_in[e][~keep[e]]}) for e in range(len(cand)))
    assert pruned.evaluated == int(keep.sum()) + stand_ins
    pruned.log_likelihood(state := pruned.encode(batch), batch, cand)
    before = pruned.evaluated
    pruned.log_likelihood(state, batch, cand)  # the same search asks again: its stand-ins are known
    assert pruned.evaluated - before == int(keep.sum())
    # chunking, batch and search independence still hold (the conformance checks)
    rep = check_localizer(resolve("gen_map"), config={**cfg, "prune_nats": 3.0}, quick=True)
    assert "candidate chunking independent" in rep["checks"]
