"""The generative training recipes: the learned per-pixel variance (``gen_variance``), ``mcloc-train --init`` and
``--kl-weight``. The variance head starts as the fixed sigma, so weights trained with it load and score
unchanged; it reaches likelihoods no fixed sigma can; --init refuses weights that do not fit, and a resumed run
refuses a changed --init file; the KL weight weighs the minimized loss only; a run written before a setting
existed resumes at its default."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from baselines.gqn.data import TrainData
from baselines.gqn.models import build
from baselines.gqn.nets.draw import STD_FLOOR
from baselines.gqn.presets import PRESETS
from baselines.gqn.train import TrainConfig, TrainError, losses, start_from, train


def _cfg(data: Path, out: Path, **over: object) -> TrainConfig:
    base = dict(model="gen_att", preset="tiny", data=str(data), out=str(out), iterations=4, batch=4, context=3,
                val_scenes=1, val_every=4, val_batches=1, checkpoint_every=2, log_every=2, precision="fp32")
    base.update(over)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def fixed_run(train_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fixed") / "run"
    train(_cfg(train_data, out), progress=False)
    return out / "last.pt"


def test_the_head_starts_as_the_fixed_sigma(train_data: Path, fixed_run: Path) -> None:
    fixed = build("gen_att", PRESETS["tiny"])
    fixed.load_state_dict(torch.load(fixed_run, weights_only=True)["model"])
    var = build("gen_att", PRESETS["tiny_var"])
    start_from(var, TrainConfig(model="gen_att", preset="tiny_var", init=str(fixed_run)))
    b = TrainData(train_data, val_scenes=1).batch(0, 0, 3, 3)
    with torch.no_grad():
        ll_f, kl_f = fixed.elbo_terms(fixed.prepare(b.context_images, b.context_poses, b.target_image),
                                      b.target_pose, b.target_image, 0.3)
        ll_v, kl_v = var.elbo_terms(var.prepare(b.context_images, b.context_poses, b.target_image),
                                    b.target_pose, b.target_image, 0.3)
    assert torch.equal(kl_f, kl_v)
    assert torch.allclose(ll_f, ll_v, rtol=1e-5, atol=0.0)   # 0.3 up to the float rounding of softplus's inverse


def test_a_learned_variance_reaches_a_likelihood_no_fixed_sigma_can(train_data: Path) -> None:
    # with sigma 0.3 fixed, -log N(x | m, 0.3^2) >= log 0.3 + log(2 pi) / 2 per pixel, whatever the mean
    b = TrainData(train_data, val_scenes=1).batch(0, 0, 4, 3)
    dims = b.target_image[0].numel()
    bound = dims * (math.log(0.3) + 0.5 * math.log(2 * math.pi))
    torch.manual_seed(0)
    net = build("gen", PRESETS["tiny_var"])
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(60):
        loss, stats = losses(net, "gen", b, 0.3, False)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert stats["recon"] < bound - 0.1 * abs(bound)
    with torch.no_grad():
        _, _, _, std = net.draw.run(net.prepare(b.context_images, b.context_poses, b.target_image),
                                    b.target_pose, 1, target=b.target_image)
    assert std is not None and float(std.min()) >= STD_FLOOR and float(std.mean()) < 0.3


def test_the_annealing_widens_the_learned_sigma(train_data: Path) -> None:
    net = build("gen", PRESETS["tiny_var"])
    b = TrainData(train_data, val_scenes=1).batch(0, 0, 2, 3)
    with torch.no_grad():
        p = net.prepare(b.context_images, b.context_poses, b.target_image)
        at_end, _ = net.elbo_terms(p, b.target_pose, b.target_image, 0.3)
        wide, _ = net.elbo_terms(p, b.target_pose, b.target_image, 1.5)
        fixed = build("gen", PRESETS["tiny"])
        fixed.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith("draw.scale")})
        ref, _ = fixed.elbo_terms(fixed.prepare(b.context_images, b.context_poses, b.target_image), b.target_pose,
                                  b.target_image, 1.5)
    assert not torch.allclose(at_end, wide)
    assert torch.allclose(wide, ref, rtol=1e-5, atol=0.0)   # 0.3 + (1.5 - 0.3): the fixed model's 1.5


def test_init_refuses_weights_that_do_not_fit(train_data: Path, tmp_path: Path, fixed_run: Path) -> None:
    var_run = tmp_path / "var"
    train(_cfg(train_data, var_run, preset="tiny_var", init=str(fixed_run), iterations=2), progress=False)
    with pytest.raises(TrainError, match=r"--init .*parameters it lacks: draw\.scale"):
        train(_cfg(train_data, tmp_path / "back", init=str(var_run / "last.pt")), progress=False)
    with pytest.raises(TrainError, match=r"--init: .*holds a 'gen_att' model, not 'gen'"):
        train(_cfg(train_data, tmp_path / "gen", model="gen", init=str(fixed_run)), progress=False)
    with pytest.raises(TrainError, match=r"--init .*missing\.pt does not exist"):
        TrainConfig(model="gen", init=str(tmp_path / "missing.pt")).resolved()
    assert not (tmp_path / "back").exists() or not (tmp_path / "back" / "last.pt").exists()


def test_a_resumed_run_takes_its_init_moved_and_refuses_it_changed(train_data: Path, tmp_path: Path, fixed_run: Path) -> None:
    init = tmp_path / "init.pt"
    shutil.copy(fixed_run, init)
    out = tmp_path / "run"
    cfg = _cfg(train_data, out, preset="tiny_var", init=str(init), iterations=2)
    train(cfg, progress=False)
    rec = torch.load(out / "last.pt", weights_only=True)
    assert "init_sha256" in rec["config"]
    from baselines.gqn.bundled import bundle, sha256
    card = json.loads(bundle(out, tmp_path / "bundles").with_suffix(".json").read_text())
    assert card["init"] == {"path": str(init), "sha256": sha256(init)}   # --init names a path that may change
    train(_cfg(train_data, tmp_path / "other", iterations=2, seed=1), progress=False)
    moved = tmp_path / "moved.pt"   # the same weights elsewhere: the digest, not the path, names them
    shutil.copy(init, moved)
    train(_cfg(train_data, out, preset="tiny_var", init=str(moved), iterations=3), resume=True, progress=False)
    shutil.copy(tmp_path / "other" / "last.pt", init)
    with pytest.raises(TrainError, match="init_sha256"):
        train(_cfg(train_data, out, preset="tiny_var", init=str(init), iterations=4), resume=True, progress=False)


def test_the_plugin_scores_with_the_learned_variance(train_data: Path, tmp_path: Path, fixed_run: Path) -> None:
    from benchmark.episodes import EpisodeSource
    from benchmark.harness import make_localizer

    run = tmp_path / "var"
    train(_cfg(train_data, run, preset="tiny_var", init=str(fixed_run), iterations=2), progress=False)
    src = EpisodeSource(train_data, split="train")
    (spec,) = src.specs((5,), 0, 1)
    batch = src.batch([spec])
    cand = src.poses([spec])[:, -1:].repeat(3, 1)
    cand[0, 1:, 0] += np.array([0.3, -0.3])
    scores = {}
    for preset, ck in (("tiny_var", run / "last.pt"), ("tiny", fixed_run)):
        loc = make_localizer("gen_att", {"preset": preset, "precision": "fp32", "temperature": 1.0}, "cpu", ck)
        scores[preset] = loc.log_likelihood(loc.encode(batch), batch, cand)
    assert np.isfinite(scores["tiny_var"]).all() and not np.allclose(scores["tiny_var"], scores["tiny"])
    with pytest.raises(Exception, match="sizes"):
        make_localizer("gen_att", {"preset": "tiny", "precision": "fp32"}, "cpu", run / "last.pt")


def test_the_kl_weight_weighs_the_minimized_loss_and_logs_the_elbo(train_data: Path) -> None:
    b = TrainData(train_data, val_scenes=1).batch(0, 0, 3, 3)
    torch.manual_seed(0)
    net = build("gen", PRESETS["tiny_var"])
    with torch.no_grad():
        ll, kl = net(b.context_images, b.context_poses, b.target_image, b.target_pose, 0.3, False)
        loss1, stats1 = losses(net, "gen", b, 0.3, False)
        loss3, stats3 = losses(net, "gen", b, 0.3, False, 3.0)
    assert torch.allclose(loss1, (kl.sum(1) - ll).mean()) and torch.allclose(loss3, (3 * kl.sum(1) - ll).mean())
    assert stats1 == stats3 and float(kl.sum(1).mean()) > 0
    for bad in (0.0, -1.0, float("nan"), 1000.0):
        with pytest.raises(TrainError, match="--kl-weight"):
            TrainConfig(model="gen", kl_weight=bad).resolved()


def test_a_run_from_before_a_setting_existed_resumes_at_its_default(train_data: Path, tmp_path: Path) -> None:
    from baselines.gqn import checkpoint

    out = tmp_path / "run"
    train(_cfg(train_data, out, iterations=2), progress=False)
    blob = checkpoint.load(out / "last.pt")
    old = {k: v for k, v in blob["config"].items() if k not in ("kl_weight", "init")}   # as an older mcloc wrote it
    checkpoint.save(out / "last.pt", blob["model"], old, blob["iteration"], blob["optimizer"], blob["extra"])
    train(_cfg(train_data, out, iterations=4), resume=True, progress=False)
    assert checkpoint.load(out / "last.pt")["iteration"] == 4
    with pytest.raises(TrainError, match="kl_weight"):
        train(_cfg(train_data, out, iterations=6, kl_weight=2.0), resume=True, progress=False)


def test_the_ranking_term_is_softplus_of_the_displaced_poses_elbo_less_the_truths(train_data: Path) -> None:
    import torch.nn.functional as F

    from baselines.gqn.train import RANK_FAR, RANK_NEAR, displaced

    data = TrainData(train_data, val_scenes=1)
    b = data.batch(0, 0, 4, 3)
    cfg = TrainConfig(model="gen_att", rank_weight=2.0)
    other = displaced(cfg, b, 5)
    moved = torch.linalg.vector_norm(other[:, :2] - b.target_pose[:, :2], dim=1)
    assert torch.all((moved >= RANK_NEAR - 1e-6) & (moved <= RANK_FAR + 1e-6))
    assert torch.equal(other[:, 2:], b.target_pose[:, 2:])
    assert torch.equal(other, displaced(cfg, b, 5)) and not torch.equal(other, displaced(cfg, b, 6))
    torch.manual_seed(0)
    net = build("gen_att", PRESETS["tiny"])
    with torch.no_grad():
        p = net.prepare(b.context_images, b.context_poses, b.target_image)
        lt, kt = net.elbo_terms(p, b.target_pose, b.target_image, 0.3)
        lo, ko = net.elbo_terms(p, other, b.target_image, 0.3)
        margin = (lo - ko.sum(1)) - (lt - kt.sum(1))
        plain, stats = losses(net, "gen_att", b, 0.3, False)
        ranked, rstats = losses(net, "gen_att", b, 0.3, False, 1.0, 2.0, other)
        zero, _ = losses(net, "gen_att", b, 0.3, False, 1.0, 0.0, other)
    assert torch.equal(plain, zero)
    assert torch.allclose(ranked, plain + 2.0 * F.softplus(margin).mean(), rtol=1e-6, atol=1e-4)
    assert rstats["loss"] == stats["loss"] and rstats["rank_wins"] == float((margin < 0).float().mean())
    for bad in (-1.0, float("nan"), 101.0):
        with pytest.raises(TrainError, match="--rank-weight"):
            TrainConfig(model="gen", rank_weight=bad).resolved()


def test_a_ranked_run_logs_its_margins_and_resumes_exactly(train_data: Path, tmp_path: Path) -> None:
    from baselines.gqn import checkpoint
    from baselines.gqn.runlog import read_log

    a, b = tmp_path / "a", tmp_path / "b"
    train(_cfg(train_data, a, rank_weight=1.0), progress=False)
    train(_cfg(train_data, b, rank_weight=1.0, iterations=2), progress=False)
    train(_cfg(train_data, b, rank_weight=1.0), resume=True, progress=False)
    wa, wb = checkpoint.load(a / "last.pt")["model"], checkpoint.load(b / "last.pt")["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    rows = read_log(a)
    assert all("rank_margin" in r and 0.0 <= r["rank_wins"] <= 1.0 for r in rows)
    assert "val_rank_margin" in rows[-1]
