"""Bundled checkpoints and the figure commands: a bundle holds float16 weights that score like the run they
came from, its card's training command reproduces those weights, the benchmark loads it when no --checkpoint
is given and records which, and the figure commands draw from real checkpoints."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from baselines.gqn import bundled, checkpoint, shipped
from baselines.gqn.presets import PRESETS, SHIPPED
from baselines.gqn.train import TrainConfig, train
from benchmark.episodes import EpisodeBatch
from benchmark.harness import BenchConfig, BenchError, run
from benchmark.report import markdown_table
from benchmark.results import Results
from walker.checks import dataset_fingerprint
from walker.shards import sha256

TRAIN = [sys.executable, "-m", "baselines.gqn.cli"]


def _train(data: Path, out: Path, model: str, iterations: int = 6, preset: str = "tiny") -> Path:
    train(TrainConfig(model=model, preset=preset, data=str(data), out=str(out), iterations=iterations, batch=4,
                      context=3, val_scenes=1, val_every=3, val_batches=1, checkpoint_every=3, log_every=1,
                      precision="fp32"), progress=False)
    return out


@pytest.fixture(scope="module")
def disc_run(train_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _train(train_data, tmp_path_factory.mktemp("runs") / "disc", "disc")


def _bench(data: Path, out: Path, checkpoint_path: Path | None = None) -> Results:
    path = run(BenchConfig("disc", data, out, contexts=(5,), config={"preset": "tiny"}, checkpoint=checkpoint_path, figures=0))
    return Results.load(path)


def test_a_bundle_is_float16_weights_with_a_card_and_scores_like_its_run(disc_run: Path, train_data: Path,
                                                                         tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "weights"
    out = bundled.bundle(disc_run, folder, dataset_command="mcloc-gen --preset tiny", note="test")
    assert out == folder / "disc-tiny.pt"
    blob = checkpoint.load(out, "disc")                      # weights_only: nothing unpickled
    assert "optimizer" not in blob
    assert all(v.dtype == torch.float16 for v in blob["model"].values() if v.is_floating_point())
    assert out.stat().st_size < 0.6 * (disc_run / "last.pt").stat().st_size
    card = bundled.card("disc", "tiny", folder)
    assert card["sha256"] == sha256(out)
    assert card["iterations"] == 6
    assert card["dataset"] == {"command": "mcloc-gen --preset tiny", "fingerprint": dataset_fingerprint(train_data),
                               "scenes": {"test": 2, "train": 4}}
    assert card["wall_s"] > 0 and card["validation"]["loss"] > 0 and card["train"]["loss"] > 0
    assert card["train_rows"] == 6 and card["note"] == "test"

    # no --checkpoint: the harness loads the bundle and records it
    monkeypatch.setattr(shipped, "WEIGHTS", folder)
    res = _bench(train_data, tmp_path / "bundled")
    assert res.header.model.checkpoint == str(out)
    assert res.header.model.checkpoint_sha256 == card["sha256"]
    assert res.header.model.checkpoint_trained_on == dataset_fingerprint(train_data)
    full = _bench(train_data, tmp_path / "full", disc_run / "last.pt")
    a = np.array([e["xy_logp_true"] for e in res.episodes])
    b = np.array([e["xy_logp_true"] for e in full.episodes])
    assert np.abs(a - b).max() < 0.05                          # float16 storage barely moves the scores
    assert not np.array_equal(a, np.full_like(a, a[0]))


def test_without_a_bundle_or_checkpoint_the_run_is_refused_with_how_to_train(train_data: Path, tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(shipped, "WEIGHTS", tmp_path / "empty")
    with pytest.raises(BenchError, match=r"ships none for this preset: train them with `mcloc-train --model disc"):
        _bench(train_data, tmp_path / "res")


def test_the_cards_training_command_reproduces_the_weights(disc_run: Path, tmp_path: Path) -> None:
    card = bundled.bundle(disc_run, tmp_path / "w", dataset_command="x") and bundled.card("disc", "tiny", tmp_path / "w")
    args = shlex.split(card["training_command"])
    assert args[0] == "mcloc-train"
    args[args.index("--out") + 1] = str(tmp_path / "again")
    r = subprocess.run([*TRAIN, *args[1:], "--no-progress"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    a, b = checkpoint.load(disc_run / "last.pt")["model"], checkpoint.load(tmp_path / "again" / "last.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow  # two tiny training runs: seconds
def test_a_continued_generative_runs_card_command_trains_its_checkpoint_from_scratch(train_data: Path,
                                                                                      tmp_path: Path) -> None:
    """A run started with --iterations 20 (sigma annealed over 2) and continued to 40 with --resume: the card
    names 40 iterations and the schedule of the first start, and that command alone gives the same weights."""
    run_dir = tmp_path / "gen"
    kw = {"model": "gen", "preset": "tiny", "data": str(train_data), "out": str(run_dir), "batch": 4, "context": 3,
          "val_scenes": 1, "val_every": 50, "val_batches": 1, "checkpoint_every": 50, "log_every": 5,
          "precision": "fp32"}
    train(TrainConfig(iterations=20, **kw), progress=False)
    train(TrainConfig(iterations=40, **kw), resume=True, progress=False)
    card = bundled.bundle(run_dir, tmp_path / "w", dataset_command="x") and bundled.card("gen", "tiny", tmp_path / "w")
    args = shlex.split(card["training_command"])
    assert card["iterations"] == 40
    assert args[args.index("--iterations") + 1] == "40" and args[args.index("--anneal-iterations") + 1] == "2"
    args[args.index("--out") + 1] = str(tmp_path / "again")
    r = subprocess.run([*TRAIN, *args[1:], "--no-progress"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    a, b = checkpoint.load(run_dir / "last.pt")["model"], checkpoint.load(tmp_path / "again" / "last.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    r = subprocess.run([*TRAIN, *args[1:], "--iterations", "50", "--anneal-iterations", "3", "--resume",
                        "--no-progress"], capture_output=True, text=True)
    assert r.returncode == 2 and "anneals sigma over 2 iterations, not --anneal-iterations 3" in r.stderr


def test_the_report_says_when_the_checkpoint_was_trained_on_other_data(disc_run: Path, train_data: Path,
                                                                       tmp_path: Path) -> None:
    res = _bench(train_data, tmp_path / "res", disc_run / "last.pt")
    assert "trained on dataset" not in markdown_table(res)
    d = json.loads(json.dumps(res.header.to_json()))
    d["model"]["checkpoint_trained_on"] = "0123456789abcdef"
    other = Results(type(res.header).from_json(d), res.created, res.versions, res.metrics, res.components,
                    res.per_context, res.episodes, res.timing)
    assert (f"note: the checkpoint was trained on dataset 0123456789abcdef, not on the scored dataset "
            f"{dataset_fingerprint(train_data)}") in markdown_table(other)


@pytest.mark.slow
def test_figure_commands_draw_from_checkpoints(train_data: Path, tmp_path: Path) -> None:
    from click.testing import CliRunner

    from baselines.gqn.cli import main

    runs = {m: _train(train_data, tmp_path / m, m, iterations=2) for m in ("gen", "gen_att", "disc_att")}
    cfg = ["--data", str(train_data), "--k", "3", "--scenes", "2"]
    for cmd, models in (("sample", ("gen", "gen_att")), ("attention", ("gen_att", "disc_att"))):
        argv = [cmd, *cfg, "--out", str(tmp_path / f"{cmd}.png")]
        for m in models:
            argv += ["--model", m, "--checkpoint", str(runs[m] / "last.pt")]
        r = CliRunner().invoke(main, argv)  # in this process: the entry point is the other tests' (TRAIN)
        assert r.exit_code == 0, r.output
        assert (tmp_path / f"{cmd}.png").read_bytes()[:4] == b"\x89PNG"
    r = CliRunner().invoke(main, ["curves", *(str(p) for p in runs.values()), "--out", str(tmp_path / "c.png")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    r = CliRunner().invoke(main, ["sample", *cfg, "--model", "disc", "--out", str(tmp_path / "x.png")])
    assert r.exit_code == 2 and "this figure is drawn for gen, gen_att" in r.stderr


@pytest.mark.parametrize(("model", "preset"), [("gen_att", "tiny"), ("disc_att", "tiny"), ("gen_att", "tiny_match")])
def test_attention_maps_follow_the_context_images(train_data: Path, tmp_path: Path, model: str, preset: str) -> None:
    """Permuting the context (image, pose) pairs permutes the per-image attention maps the same way (also for
    gen_att's matching reader, which has one query per target location)."""
    from baselines.gqn.figures import _episodes, attention_maps, trained_network
    from walker.labels import to_model_vector

    run_dir = _train(train_data, tmp_path / model, model, iterations=2, preset=preset)
    net = trained_network(model, run_dir / "last.pt")
    batch, poses, _ = _episodes(train_data, 3, 2)
    t7 = torch.from_numpy(to_model_vector(poses[:, -1].astype(np.float32)))
    heat, mass = attention_maps(model, net, batch, t7)
    assert heat.shape == (2, 3, 32, 32) and (heat >= 0).all() and heat.sum() > 0
    layers = PRESETS[preset].layers if model == "gen_att" else PRESETS[preset].att_layers
    np.testing.assert_allclose(mass.sum(1), layers, rtol=1e-5)   # each layer's weights sum to 1 per scene
    perm = [2, 0, 1]
    shuffled = EpisodeBatch.of(batch.context_images[:, perm], batch.context_poses[:, perm], batch.target_images)
    heat2, mass2 = attention_maps(model, net, shuffled, t7)
    np.testing.assert_allclose(heat2, heat[:, perm], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(mass2, mass[:, perm], rtol=1e-4, atol=1e-6)


@pytest.fixture(scope="module")
def paper_like_split(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny test split of the paper's worlds (what the bundled models were trained on): 7 test scenes of 30
    frames at 64 x 64 (the benchmark scores them at 32 x 32, downscaled as it does the full data)."""
    from walker.config import GenConfig
    from walker.generate import generate
    from walker.presets import preset

    out = tmp_path_factory.mktemp("paper_like") / "data"
    cfg = preset("paper", scenes=8, size=64, shard_size=8, test_fraction=0.875, policy={"frames": 30})
    generate(GenConfig.from_dict(cfg), out, workers=1)
    return out


# What each bundled model must beat `uniform` on: a metric (higher is better) summed over the context sizes
# given, and by how much. The margin is what separates trained weights from the preset's seeded initial ones
# on this split. `disc` (small_match): its initial weights already score 7.2 nats above uniform's summed
# xy_logp (the panorama's kernel maps around the context poses are a prior from the start), the bundled ones
# 10.5 above it. `disc_att` (small_match), on yaw: initial weights 0.85 nats above uniform's summed yaw_logp,
# the bundled ones 1.75 above it. The generative ones at one context size each, the one where the bundle leads
# most, to keep the slow suite's scoring small (perf/results/bundled_margins_gen*.txt, AMD EPYC): `gen`
# (`small`, trained with the ranking term) on xy_logp at k = 10, initial weights 9.82 below uniform, the
# bundled ones 1.66 above, the former bundle without the ranking term 0.66 below (k = 5: 1.57 above; k = 20:
# 0.96 above); `gen_att` (small_match, trained with the ranking term) on xy_logp at k = 10, initial weights 2.87
# below, the bundled ones 3.15 above, the former bundle without the ranking term 1.42 above (k = 5: 1.48 below,
# 1.44 above; k = 20: 3.66 below, 2.54 above). perf/bundled_margins.py measures these margins.
BEATS_UNIFORM = {"disc": ("xy_logp", (5, 10, 20), 9.0), "disc_att": ("yaw_logp", (5, 10, 20), 1.3),
                 "gen": ("xy_logp", (10,), 1.0), "gen_att": ("xy_logp", (10,), 2.0)}


def test_only_models_that_beat_uniform_ship_one_each_at_its_plugins_preset() -> None:
    shipped = {p.stem for p in bundled.WEIGHTS.glob("*.pt")}
    assert shipped == {f"{m}-{SHIPPED[m]}" for m in BEATS_UNIFORM}


@pytest.mark.parametrize("model", [pytest.param(m, marks=pytest.mark.slow) if m in ("gen", "gen_att") else m
                                   for m in sorted(BEATS_UNIFORM)])
def test_each_bundled_checkpoint_beats_uniform(model: str, paper_like_split: Path, tmp_path: Path) -> None:
    ck = bundled.bundled_checkpoint(model, SHIPPED[model])
    assert ck is not None, f"the repository ships {model}-{SHIPPED[model]}.pt"
    card = bundled.card(model, SHIPPED[model])
    assert card["sha256"] == sha256(ck)
    metric, contexts, margin = BEATS_UNIFORM[model]
    kw = {"contexts": contexts, "figures": 0, "search": "coarse"}
    mine = Results.load(run(BenchConfig(model, paper_like_split, tmp_path, **kw))).per_context
    base = Results.load(run(BenchConfig("uniform", paper_like_split, tmp_path, **kw))).per_context
    ours = sum(mine[str(k)][metric]["value"] for k in contexts)
    theirs = sum(base[str(k)][metric]["value"] for k in contexts)
    assert ours - theirs > margin, f"{model}: {metric} {ours:.4g} (sum over k) against uniform's {theirs:.4g}"


def test_scoring_a_model_imports_neither_training_nor_bundling() -> None:
    code = ("import sys\nfrom pathlib import Path\nfrom baselines.learned import Disc\nd = Disc()\n"
            "d.load_checkpoint(d.default_checkpoint())\n"
            "print(sorted(m for m in sys.modules if m in ('baselines.gqn.train', 'baselines.gqn.bundled', "
            "'baselines.gqn.data', 'baselines.gqn.cli')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
