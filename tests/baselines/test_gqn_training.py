"""Training proves the models learn (each overfits a handful of examples; the ELBO then prefers the true pose;
the discriminative NLL is the benchmark's logp), and mcloc-train keeps its promises: same seed same weights,
bit-exact resume after a real SIGKILL, safe checkpoints with clear refusals, DDP equal to one process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from baselines.gqn import checkpoint
from baselines.gqn.data import TrainData
from baselines.gqn.models import DiscriminativeGQN, build
from baselines.gqn.presets import PRESETS
from baselines.gqn.train import TrainConfig, losses, train
from benchmark.belief import PoseBelief
from benchmark.episodes import POSITION_SCALE
from benchmark.metrics import score_batch
from tests.conftest import sigint_at_default
from walker.labels import EPISODE_POSITION_SCALE, episode_frame, to_model_vector
from walker.torch_data import ContextTargetDataset

TRAIN = [sys.executable, "-m", "baselines.gqn.cli"]
TINY = PRESETS["tiny"]


_OVERFIT: dict[tuple[str, int], tuple[torch.nn.Module, object, list[float]]] = {}


def _overfit(model: str, data: TrainData, iterations: int = 120) -> tuple[torch.nn.Module, object, list[float]]:
    """``model`` trained on 4 fixed examples (fp32, tiny preset); computed once per model and length."""
    if (model, iterations) not in _OVERFIT:
        _OVERFIT[model, iterations] = _fit(model, data, iterations)
    return _OVERFIT[model, iterations]


def _fit(model: str, data: TrainData, iterations: int) -> tuple[torch.nn.Module, object, list[float]]:
    torch.manual_seed(0)
    net = build(model, TINY)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    b = data.batch(0, 0, 4, 3)
    hist = []
    for _ in range(iterations):
        loss, stats = losses(net, model, b, 0.3, False)
        opt.zero_grad()
        loss.backward()
        opt.step()
        hist.append(stats["recon" if model.startswith("gen") else "loss"])
    return net.eval(), b, hist


def test_training_examples_are_the_episode_frame_of_context_target_dataset(train_data: Path) -> None:
    data = TrainData(train_data, val_scenes=1)
    ds = ContextTargetDataset(train_data, "train", k=3, image_size=32)
    ex = ds[0]
    frames = ds.frames_for(0)
    b = data.examples(np.array([0]), frames[None])
    assert torch.equal(b.context_images[0], ex["context_images"]) and torch.equal(b.target_image[0], ex["target_image"])
    assert torch.allclose(b.context_poses[0], ex["context_poses"], atol=1e-6)
    assert torch.allclose(b.target_pose[0], ex["target_pose"], atol=1e-6)
    raw = data.raw[0, frames]
    assert np.allclose(b.poses5[0], episode_frame(raw, 3, EPISODE_POSITION_SCALE))
    assert EPISODE_POSITION_SCALE == POSITION_SCALE


@pytest.mark.parametrize("model,factor", [("gen", 3.0), ("gen_att", 3.0), ("disc", 3.0), ("disc_att", 3.0)])
def test_each_model_overfits_a_handful_of_examples(train_data: Path, model: str, factor: float) -> None:
    _, _, hist = _overfit(model, TrainData(train_data, val_scenes=1))
    assert hist[-1] < hist[0] / factor, f"{model}: loss {hist[0]:.4g} -> {hist[-1]:.4g} in {len(hist)} iterations"


@pytest.mark.parametrize("model", ["gen", "gen_att"])
def test_overfit_elbo_prefers_the_true_pose_to_a_far_one(train_data: Path, model: str) -> None:
    net, b, _ = _overfit(model, TrainData(train_data, val_scenes=1))
    far5 = b.poses5[:, -1].copy()
    far5[:, 0] += 1.0
    far5[:, 3] += 180.0
    far = torch.from_numpy(to_model_vector(far5.astype(np.float32)))
    with torch.no_grad():
        p = net.prepare(b.context_images, b.context_poses, b.target_image)
        ll_t, kl_t = net.elbo_terms(p, b.target_pose, b.target_image, 0.3)
        ll_f, kl_f = net.elbo_terms(p, far, b.target_image, 0.3)
    assert torch.all(ll_t - kl_t.sum(1) > ll_f - kl_f.sum(1))


def test_discriminative_nll_is_the_benchmarks_logp(train_data: Path) -> None:
    net, b, _ = _overfit("disc", TrainData(train_data, val_scenes=1), iterations=30)
    with torch.no_grad():
        maps = net(b.context_images, b.context_poses, b.target_image)
    nll = DiscriminativeGQN.nll(maps, b.target_cells).numpy()
    belief = PoseBelief(**{c: maps[c].double().numpy() for c in ("xy", "z", "yaw", "pitch")})
    belief.validate(4, atol=1e-5)
    rows = score_batch(belief, b.poses5[:, -1], b.poses5[:, :-1], POSITION_SCALE)
    for r, n in zip(rows, nll, strict=True):
        got = [r["xy_logp_true"], r["z_logp_true"], r["yaw_logp_true"], r["pitch_logp_true"]]
        assert np.allclose(got, -n, atol=1e-4)


def _cfg(data: Path, out: Path, **over: object) -> TrainConfig:
    base = dict(model="gen_att", preset="tiny", data=str(data), out=str(out), iterations=12, batch=4, context=3,
                val_scenes=1, val_every=6, val_batches=1, checkpoint_every=4, log_every=2, precision="fp32")
    base.update(over)
    return TrainConfig(**base)


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return checkpoint.load(path)["model"]


def test_same_seed_same_checkpoint_and_resume_continues_exactly(train_data: Path, tmp_path: Path) -> None:
    train(_cfg(train_data, tmp_path / "a"), progress=False)
    train(_cfg(train_data, tmp_path / "b"), progress=False)
    wa, wb = _weights(tmp_path / "a" / "last.pt"), _weights(tmp_path / "b" / "last.pt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    # stop at 8, then continue to 12 (iterations may grow on --resume)
    train(_cfg(train_data, tmp_path / "c", iterations=8), progress=False)
    train(_cfg(train_data, tmp_path / "c"), resume=True, progress=False)
    wc = _weights(tmp_path / "c" / "last.pt")
    assert all(torch.equal(wa[k], wc[k]) for k in wa)
    log = [json.loads(x) for x in (tmp_path / "c" / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in log] == [2, 4, 6, 8, 10, 12]
    assert all(r["kl_0"] >= 0 and "kl_1" in r for r in log)
    other = _weights(train(_cfg(train_data, tmp_path / "d", seed=1), progress=False) and tmp_path / "d" / "last.pt")
    assert not all(torch.equal(wa[k], other[k]) for k in wa)


@pytest.mark.slow
def test_compiled_steps_compute_the_eager_loss_and_a_switch_is_recorded_and_replayed(train_data: Path,
                                                                                     tmp_path: Path) -> None:
    """1 eager iteration, then 7 with --compile --resume: the compiled losses match an all-eager run's, the run
    records where it switched, and the card's two commands replay it bit for bit. A compiled run steps eagerly
    while sigma anneals (a new sigma each step would compile a new graph): iteration 1 is eager too."""
    from baselines.gqn import bundled

    kw = {"model": "gen", "iterations": 8, "checkpoint_every": 4, "log_every": 1, "anneal_iterations": 2}
    train(_cfg(train_data, tmp_path / "eager", **kw), progress=False)
    # the run and its replay each in fresh processes, so that nothing of this one (threads, compiled graphs)
    # differs between them
    args = ["--model", "gen", "--preset", "tiny", "--data", str(train_data), "--out", str(tmp_path / "mixed"),
            "--batch", "4", "--context", "3", "--val-scenes", "1", "--val-every", "50", "--checkpoint-every", "4",
            "--log-every", "1", "--precision", "fp32", "--anneal-iterations", "2", "--no-progress"]
    for extra in (["--iterations", "1"], ["--iterations", "8", "--compile", "--resume"]):
        r = subprocess.run([*TRAIN, *args, *extra], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    eager, mixed = ([json.loads(x) for x in (tmp_path / r / "log.jsonl").read_text().splitlines()]
                    for r in ("eager", "mixed"))
    assert [(r["compiled"], r["sigma"] > 0.3) for r in mixed] == [(False, True)] * 2 + [(True, False)] * 6
    np.testing.assert_allclose([r["loss"] for r in mixed], [r["loss"] for r in eager], rtol=1e-4)
    blob = checkpoint.load(tmp_path / "mixed" / "last.pt")
    assert blob["config"]["compile_segments"] == [[0, False], [1, True]]
    cmd = bundled.training_command({**blob["config"], "out": str(tmp_path / "again")}, 8)
    first, second = cmd.split(" && ")
    assert "--iterations 1" in first and "--compile" not in first
    assert "--iterations 8" in second and second.endswith("--compile --resume")
    for c in (first, second):
        r = subprocess.run([*TRAIN, *c.split()[1:], "--no-progress"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    wa, wb = _weights(tmp_path / "mixed" / "last.pt"), _weights(tmp_path / "again" / "last.pt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def _stop_args(train_data: Path) -> list[str]:
    return ["--model", "disc", "--preset", "tiny", "--data", str(train_data), "--batch", "4", "--context", "3",
            "--val-scenes", "1", "--val-every", "1000", "--checkpoint-every", "1000", "--log-every", "5",
            "--precision", "fp32", "--no-progress", "--threads", "1", "--iterations", "200"]


@pytest.fixture(scope="module")
def never_stopped(train_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    ref = tmp_path_factory.mktemp("never_stopped")
    subprocess.run([*TRAIN, *_stop_args(train_data), "--out", str(ref)], check=True, capture_output=True)
    return ref


@pytest.mark.slow
def test_resume_after_sigkill_is_bit_exact(train_data: Path, tmp_path: Path, never_stopped: Path) -> None:
    """Killed between periodic checkpoints (every 5 iterations; how often a run checkpoints does not change its
    weights), resumed from the last: the weights of a run never stopped."""
    args = _stop_args(train_data)
    args[args.index("--checkpoint-every") + 1] = "5"
    run = tmp_path / "run"
    p = subprocess.Popen([*TRAIN, *args, "--out", str(run)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (run / "last.pt").exists():
        time.sleep(0.05)
    time.sleep(0.3)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    killed_at = checkpoint.load(run / "last.pt")["iteration"]
    assert 0 < killed_at < 200, "the run finished before the kill; the test needs a longer run"
    subprocess.run([*TRAIN, *args, "--out", str(run), "--resume"], check=True, capture_output=True)
    a, b = _weights(never_stopped / "last.pt"), _weights(run / "last.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not list(run.glob("*.tmp"))


@pytest.mark.slow
def test_a_stop_checkpoints_the_step_it_stops_at_and_the_resume_is_bit_exact(train_data: Path, tmp_path: Path,
                                                                             never_stopped: Path) -> None:
    """Slurm's SIGTERM at a job's time limit, to the process group (Ctrl-C takes the same handler: the unit test
    above sends both): the step in progress finishes, a checkpoint is written at it (none would be before
    iteration 1000 otherwise) and the run exits with 143; --resume then ends on the weights of a run never
    interrupted."""
    args, ref, sig = _stop_args(train_data), never_stopped, signal.SIGTERM
    run = tmp_path / "run"
    p = subprocess.Popen([*TRAIN, *args, "--out", str(run)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True, start_new_session=True,
                         preexec_fn=sigint_at_default)
    log, deadline = run / "log.jsonl", time.time() + 120
    while time.time() < deadline and not (log.exists() and log.read_text().count("\n") >= 2):
        time.sleep(0.02)
    os.killpg(p.pid, sig)
    _, err = p.communicate(timeout=60)
    stopped_at = checkpoint.load(run / "last.pt")["iteration"]
    assert p.returncode == 128 + sig and f"checkpoint written at iteration {stopped_at}" in err, err
    assert 10 <= stopped_at < 200, "the run finished before the interrupt; the test needs a longer run"
    assert json.loads(log.read_text().splitlines()[-1])["iteration"] <= stopped_at
    r = subprocess.run([*TRAIN, *args, "--out", str(run), "--resume"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    a, b = _weights(ref / "last.pt"), _weights(run / "last.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)


def _refused(main: Any, *args: str) -> str:
    """A CLI's one-line refusal (exit 2) of ``args``, run in this process (the refusals come before any work);
    its stderr."""
    from click.testing import CliRunner

    r = CliRunner().invoke(main, list(args))
    assert r.exit_code == 2 and "Traceback" not in r.stderr and r.stderr.strip().count("\n") == 0, r.stderr
    return r.stderr


def test_checkpoint_refusals_are_one_line_errors_with_exit_2(train_data: Path, tmp_path: Path) -> None:
    train(_cfg(train_data, tmp_path / "g", model="gen", iterations=2, checkpoint_every=2), progress=False)
    good = tmp_path / "g" / "last.pt"
    base = ["--data", str(train_data), "--batch", "4", "--context", "3", "--val-scenes", "1", "--iterations", "4",
            "--precision", "fp32", "--no-progress"]
    from baselines.gqn.cli import main as train_main
    from benchmark.cli import main as bench_main

    assert "--resume" in _refused(train_main, "--model", "gen", "--preset", "tiny", *base, "--out", str(tmp_path / "g"))
    assert "preset 'tiny'" in _refused(train_main, "--model", "gen", "--preset", "small", *base, "--out",
                                       str(tmp_path / "g"), "--resume")
    assert "lr: checkpoint 0.0005 vs now 0.1" in _refused(train_main, "--model", "gen", "--preset", "tiny", *base,
                                                          "--out", str(tmp_path / "g"), "--resume", "--lr", "0.1")
    with pytest.raises(checkpoint.CheckpointError, match="holds a 'gen' model, not 'disc'"):
        checkpoint.load(good, "disc")
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(checkpoint.CheckpointError, match="not a readable checkpoint"):
        checkpoint.load(cut)
    junk = tmp_path / "junk.pt"
    junk.write_text("hello")
    with pytest.raises(checkpoint.CheckpointError, match="not a readable checkpoint"):
        checkpoint.load(junk)
    evil = tmp_path / "evil.pt"
    torch.save({"format": checkpoint.FORMAT, "x": os.system}, evil)
    with pytest.raises(checkpoint.CheckpointError, match="would run code"):
        checkpoint.load(evil)
    bench = ["run", "--model", "gen", "--config", '{"preset": "tiny"}', "--data", str(train_data), "--out",
             str(tmp_path / "res")]
    assert "not a readable checkpoint" in _refused(bench_main, *bench, "--checkpoint", str(cut))
    assert "mcloc-train --model gen" in _refused(bench_main, *bench)  # no checkpoint ships for the tiny preset


def test_a_checkpoint_scores_in_the_benchmark(train_data: Path, tmp_path: Path) -> None:
    train(_cfg(train_data, tmp_path / "d", model="disc", iterations=4), progress=False)
    ck = tmp_path / "d" / "last.pt"
    r = subprocess.run([sys.executable, "-m", "benchmark.cli", "run", "--model", "disc", "--config",
                        '{"preset": "tiny"}', "--checkpoint", str(ck), "--data", str(train_data), "--out",
                        str(tmp_path / "res"), "--contexts", "5"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "res" / "disc" / "results.json").read_text())
    assert len(res["header"]["model"]["checkpoint_sha256"]) == 64
    assert res["header"]["model"]["checkpoint"].endswith("last.pt")


@pytest.mark.slow
def test_two_gloo_processes_match_one_with_the_same_global_batch(train_data: Path, tmp_path: Path) -> None:
    """In float64 the two sides differ only by the order of the gradients' sums: |error| <= n * 2^-53 * the sum
    of |terms|, about 1e-14 here. Adam's step has a derivative in the gradient of at most lr / eps = 5e4, so six
    steps move a weight by at most ~1e-8 apart (bound 1e-7 with room), while one process's own half-batch
    gradient (no averaging) or a summed one (2x the global gradient) differs by far more."""
    args = ["--model", "gen_att", "--preset", "tiny", "--data", str(train_data), "--batch", "4", "--context", "3",
            "--val-scenes", "1", "--val-every", "1000", "--iterations", "6", "--log-every", "1", "--precision",
            "fp64", "--no-progress", "--threads", "1"]
    subprocess.run([*TRAIN, *args, "--out", str(tmp_path / "one")], check=True, capture_output=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                        "29531", "-m", "baselines.gqn.cli", *args, "--out", str(tmp_path / "two")],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-12000:]  # the ranks' own messages come before torchrun's summary
    a, b = _weights(tmp_path / "one" / "last.pt"), _weights(tmp_path / "two" / "last.pt")
    start = build("gen_att", TINY).state_dict()
    assert all(v.dtype == torch.float64 for v in a.values() if v.is_floating_point())
    assert any(not torch.allclose(a[k], start[k].double()) for k in a)
    for k in a:
        assert torch.allclose(a[k], b[k], rtol=0, atol=1e-7), (k, float((a[k] - b[k]).abs().max()))
    # the logged gradient norm is the global batch's: a sum over processes instead of the mean would double it
    logs = [[json.loads(x) for x in (tmp_path / d / "log.jsonl").read_text().splitlines()] for d in ("one", "two")]
    g1, g2 = ([r["grad_norm"] for r in log] for log in logs)
    assert len(g1) == 6 and np.allclose(g1, g2, rtol=1e-9, atol=0), (g1, g2)


def test_a_stop_signal_repeated_at_once_is_one_stop_and_a_later_one_stops_at_once(monkeypatch: pytest.MonkeyPatch
                                                                                 ) -> None:
    """Under torchrun the processes get a terminal's Ctrl-C, or Slurm's SIGTERM, twice: from the sender and again
    from torchrun. That must not cut the step short (no checkpoint); a signal sent later still does."""
    from baselines.gqn import train as tr

    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # else the handler would not be installed
    monkeypatch.setattr(tr, "REPEAT_S", 0.3)
    with tr._stop_between_steps() as flag:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGINT)  # each handler runs as its kill returns, in this thread
        except KeyboardInterrupt:
            pytest.fail("the repeated signal stopped the run at once")
        assert flag[0]
        time.sleep(0.4)
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


@pytest.mark.slow
def test_under_torchrun_a_stop_checkpoints_the_same_step_in_every_process(train_data: Path, tmp_path: Path) -> None:
    """Slurm's SIGTERM to the job (torchrun and both processes, each of which torchrun then signals again):
    the processes agree on the step to stop after, both say so, and the checkpoint is written at it (the resume
    from it is the one-process code, tested above). Processes that stopped at different steps would leave one
    waiting in an all-reduce until torchrun kills it; before the agreement none wrote a checkpoint."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                          "29541", "-m", "baselines.gqn.cli", *_stop_args(train_data), "--out", str(run)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=sigint_at_default, env=env)
    log, deadline = run / "log.jsonl", time.time() + 120
    while time.time() < deadline and not (log.exists() and log.read_text().count("\n") >= 2):
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    stopped_at = checkpoint.load(run / "last.pt")["iteration"]
    assert 10 <= stopped_at < 200, "the run finished before the stop; the test needs a longer run"
    assert err.count(f"stopped by SIGTERM (checkpoint written at iteration {stopped_at})") == 2, err[-3000:]


@pytest.mark.parametrize("model,loads", [("disc", True), ("disc_att", True), ("gen_att", False)])
def test_a_recipe_key_only_another_model_reads_does_not_refuse_a_checkpoint(tmp_path: Path, model: str,
                                                                            loads: bool) -> None:
    """A checkpoint written before a preset gained another model's recipe key (gen_match, read by gen_att only)
    still loads under that preset; for the model that reads the key it is refused."""
    from dataclasses import replace

    before = replace(PRESETS["tiny_match"], gen_match=0)
    path = tmp_path / "last.pt"
    checkpoint.save(path, build(model, before).state_dict(), {"model": model, "preset": "tiny_match",
                                                              "sizes": before.to_dict()}, 1)
    if loads:
        checkpoint.load(path, model, PRESETS["tiny_match"])
    else:
        with pytest.raises(checkpoint.CheckpointError, match="differ from the requested"):
            checkpoint.load(path, model, PRESETS["tiny_match"])
