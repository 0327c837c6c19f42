"""The far-miss diagnostic: it fails a likelihood that scores poses higher the farther they lie from the context
(the generative models' far misses), passes one that scores them lower, and runs on a real tiny model's cells."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from baselines.gqn.far_misses import FAR, context_distance, episode, lattice, lattice_mask, summarize
from benchmark.grids import X, Y

CONTEXT = np.array([[-0.3, -0.2, 0.0, 0.0, 0.0], [0.1, 0.25, 0.0, 90.0, 0.0], [0.35, -0.1, 0.0, -45.0, 0.0]])
TRUTH = np.array([0.11, 0.21, 0.0, 80.0, 0.0])   # beside the second context pose


def test_a_likelihood_that_grows_away_from_the_context_fails() -> None:
    xy = 3.0 * context_distance(CONTEXT)            # unexplored cells explain the target best
    r = episode(xy, TRUTH, CONTEXT)
    assert r["ml_to_truth"] > FAR and r["ml_to_context"] > 0.5 and r["margin"] > 0
    s = summarize([r], [5])["5"]
    assert s["far_miss_rate"] == 1.0 and s["curve"][-1] > 0 and not s["passes"]


def test_a_likelihood_that_knows_where_it_cannot_see_passes() -> None:
    d_truth = np.hypot(*np.meshgrid(X.centres - TRUTH[0], Y.centres - TRUTH[1], indexing="ij"))
    xy = -3.0 * context_distance(CONTEXT) - 10.0 * d_truth   # peaked at the truth, low far from every pose
    r = episode(xy, TRUTH, CONTEXT)
    assert r["ml_to_truth"] < X.width and r["margin"] == 0.0
    s = summarize([r], [5])["5"]
    assert s["far_miss_rate"] == 0.0 and s["curve"][0] == 0.0 and s["curve"][-1] < 0 and s["passes"]


def test_the_lattice_form_judges_only_its_cells_and_the_truths() -> None:
    keep = lattice_mask(TRUTH, 4)
    ti, tj = int(X.index(TRUTH[0])), int(Y.index(TRUTH[1]))
    assert keep[ti, tj] and keep.sum() == 25 * 25 + (ti % 4 != 2 or tj % 4 != 2)
    d_truth = np.hypot(*np.meshgrid(X.centres - TRUTH[0], Y.centres - TRUTH[1], indexing="ij"))
    xy = -10.0 * d_truth
    xy[ti + 1, tj] = 1.0                       # off the lattice: the full form's ML cell, not the lattice's
    full, cheap = episode(xy, TRUTH, CONTEXT), episode(lattice(xy, TRUTH, 4), TRUTH, CONTEXT)
    assert full["margin"] > 0 and cheap["margin"] == 0.0 and cheap["ml_to_truth"] < X.width
    far = xy.copy()
    far[2, 2] = 5.0                             # on the lattice, far from the truth: a miss in both forms
    assert episode(lattice(far, TRUTH, 4), TRUTH, CONTEXT)["ml_to_truth"] > FAR
    assert episode(lattice(far, TRUTH, 4), TRUTH, CONTEXT)["margin"] == episode(far, TRUTH, CONTEXT)["margin"]


def test_the_diagnostic_runs_on_a_tiny_models_cells(train_data: Path, tmp_path: Path) -> None:
    from baselines.gqn.calibrate import validation_specs
    from baselines.gqn.train import TrainConfig, train
    from benchmark.episodes import EpisodeSource
    from benchmark.harness import make_localizer

    run = tmp_path / "gen"
    train(TrainConfig(model="gen", preset="tiny", data=str(train_data), out=str(run), iterations=2, batch=2,
                      context=3, val_scenes=1, val_batches=1, precision="fp32"), progress=False)
    loc = make_localizer("gen", {"preset": "tiny", "precision": "fp32", "temperature": 1.0}, "cpu", run / "last.pt")
    src = EpisodeSource(train_data, split="train")
    (spec,) = validation_specs(src.n_scenes - 1, 1, src.frames, 1, (5,))
    poses = src.poses([spec])
    truth, context = poses[0, -1], poses[0, :-1]
    cx, cy = np.meshgrid(X.centres, Y.centres, indexing="ij")
    cand = np.repeat(truth[None, None], cx.size, 1)
    cand[0, :, 0], cand[0, :, 1] = cx.ravel(), cy.ravel()
    batch = src.batch([spec])
    xy = loc.log_likelihood(loc.encode(batch), batch, cand).reshape(X.n, Y.n)
    r = episode(xy, truth, context)
    assert np.isfinite(xy).all() and r["margin"] >= 0
    assert r["ml_to_truth"] == pytest.approx(np.hypot(*(np.array(r["ml_xy"]) - truth[:2])))
    assert r["margin"] == pytest.approx(xy.max() - xy[X.index(truth[0]), Y.index(truth[1])])


@pytest.mark.slow  # a model scored 2 x K times per candidate: seconds
def test_the_iwae_score_is_the_importance_weighted_bound_of_its_fixed_draws() -> None:
    import torch

    from baselines.learned import GenAtt
    from benchmark.checker import check_localizer, synthetic_batch
    from walker.labels import to_model_vector

    cfg = {"preset": "tiny_match", "precision": "fp32", "temperature": 1.0}
    one = GenAtt(config={**cfg, "score": "iwae", "samples": 1})   # seeded weights: the arithmetic, not a skill
    many = GenAtt(config={**cfg, "score": "iwae", "samples": 3})
    batch, truth = synthetic_batch(b=2, k=5, seed=3)
    cand = np.repeat(truth[:, None], 4, 1)
    cand[:, :, 0] += np.linspace(-0.4, 0.4, 4)
    # one draw: log p(target | z) + log p(z) - log q(z | target) at the draw z = mean + std * eps, by hand
    net, eps = one.net, one._iwae_noise()[0]
    with torch.no_grad():
        state = one.encode(batch)
        q = one._tensor(to_model_vector(cand)).reshape(-1, 7)
        ratio: list = []
        ll, _ = net.elbo_terms(state["prepared"], q, state["target"], one.sigma, 4, noise=eps, log_ratio=ratio)
        by_hand = (ll + torch.stack(ratio, 1).sum(1)).double().reshape(2, 4).numpy()
    assert np.allclose(one.log_likelihood(state, batch, cand), by_hand, rtol=0, atol=1e-6)
    # K draws: log of the mean of the K weights, the first of which is the one-draw score (the same seed)
    first = many._iwae_noise()[0]
    assert all(torch.equal(a, b) for a, b in zip(first, eps, strict=True))
    k3 = many.log_likelihood(many.encode(batch), batch, cand)
    assert np.all(k3 >= by_hand - np.log(3) - 1e-6)  # the mean of 3 weights is at least a third of the first
    rep = check_localizer(GenAtt, config={**cfg, "score": "iwae", "samples": 2}, quick=True)
    assert "candidate chunking independent" in rep["checks"] and "deterministic" in rep["checks"]


@pytest.mark.parametrize("preset", ["tiny", "tiny_var"])
def test_the_prior_score_is_the_density_of_the_prior_mean_image(preset: str) -> None:
    import torch

    from baselines.gqn.nets.draw import normal_loglik
    from baselines.learned import Gen
    from benchmark.checker import check_localizer, synthetic_batch
    from walker.labels import to_model_vector

    cfg = {"preset": preset, "precision": "fp32", "temperature": 1.0, "score": "prior"}
    loc = Gen(config=cfg)
    batch, truth = synthetic_batch(b=2, k=5, seed=3)
    cand = np.repeat(truth[:, None], 3, 1)
    cand[:, :, 0] += np.linspace(-0.4, 0.4, 3)
    net = loc.net
    with torch.no_grad():
        q = loc._tensor(to_model_vector(cand)).reshape(-1, 7)
        ci, cp = loc._context(batch)
        mean = net.sample(ci, cp, q.reshape(2, 3, 7)[:, 0], 1, noise=False)  # one candidate per episode
        mean_all = torch.cat([net.sample(ci, cp, q.reshape(2, 3, 7)[:, j], 1, noise=False)[:, None]
                              for j in range(3)], 1).flatten(0, 1)
        target = loc._tensor(batch.target_images).repeat_interleave(3, 0)
        if preset == "tiny":
            by_hand = normal_loglik(target, mean_all, loc.sigma).double().reshape(2, 3).numpy()
        else:  # the head's initial std, 0.3 everywhere (zero weights)
            by_hand = normal_loglik(target, mean_all, torch.full_like(mean_all, 0.3)).double().reshape(2, 3).numpy()
    got = loc.log_likelihood(loc.encode(batch), batch, cand)
    assert mean.shape == (2, 3, 32, 32)
    assert np.allclose(got, by_hand, rtol=1e-6, atol=1e-3)
    rep = check_localizer(Gen, config={**cfg}, quick=True)
    assert "deterministic" in rep["checks"]
