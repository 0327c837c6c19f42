"""The matching diagnostic (baselines/gqn/copy_task.py, perf/copy_task.py): its targets are what it says, it
fails an untrained model, and the disc_att recipe learns to attend to the copied image (the guard against a
recipe that cannot match, which the full-size runs in docs/models.md measure at length)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from baselines.gqn.copy_task import NEAR_STEPS, evaluate, task_batch, task_frames, uniform_nll
from baselines.gqn.data import TrainData
from baselines.gqn.models import build
from baselines.gqn.nets.mixture import param_groups
from baselines.gqn.presets import GENERATIVE, PRESETS
from baselines.gqn.train import losses

K = 5


def test_copy_and_near_copy_targets() -> None:
    rng = np.random.default_rng(0)
    frames = np.stack([rng.permutation(24)[:K + 1] for _ in range(200)])
    out, src = task_frames(frames, 24, "copy", np.random.default_rng(1))
    assert np.array_equal(out[:, :-1], frames[:, :-1])
    assert np.array_equal(out[:, -1], frames[np.arange(200), src])
    out, src = task_frames(frames, 24, "near", np.random.default_rng(1))
    step = np.abs(out[:, -1] - frames[np.arange(200), src])
    assert step.min() >= 1 and step.max() <= NEAR_STEPS and out[:, -1].min() >= 0 and out[:, -1].max() < 24


def test_a_copy_batch_targets_its_source_image_and_pose(train_data: Path) -> None:
    data = TrainData(train_data, val_scenes=1)
    b, src = task_batch(data, 0, 0, 8, K, "copy")
    rows = np.arange(8)
    assert torch.equal(b.target_image, b.context_images[rows, src])
    assert torch.allclose(b.target_pose, b.context_poses[rows, src])


@pytest.mark.parametrize("model", ["disc_att", "gen_att"])
def test_the_diagnostic_fails_an_untrained_model(train_data: Path, model: str) -> None:
    """Untrained, the appendix's attention is bias-dominated: chance mass on the source (1/k), and disc_att's maps
    are uniform; so the diagnostic can fail."""
    data = TrainData(train_data, val_scenes=1)
    b, src = task_batch(data, 0, 0, 8, K, "copy", validation=True)
    torch.manual_seed(0)
    ev = evaluate(build(model, PRESETS["tiny"]), model, b, src)
    assert abs(ev.source_mass - 1 / K) < 0.02, ev
    assert ev.chance == 1 / K and len(ev.layer_mass) == len(ev.entropy)
    if model == "disc_att":
        assert abs(ev.nll["yaw"] - uniform_nll()["yaw"]) < 0.05, ev


def _trained_on_copies(train_data: Path, model: str, sizes, iterations: int):
    """``model`` at ``sizes`` trained on the copy task (seed 0, Adam 1e-3, batch 16, k = K), evaluated on a
    held-out batch of 32."""
    data = TrainData(train_data, val_scenes=1)
    torch.manual_seed(0)
    net = build(model, sizes)
    opt = torch.optim.Adam(param_groups(net, 1e-3), lr=1e-3)
    for it in range(iterations):
        b, _ = task_batch(data, 0, it, 16, K, "copy")
        loss, _ = losses(net, model, b, 0.3, model in GENERATIVE)
        opt.zero_grad()
        loss.backward()
        opt.step()
    b, src = task_batch(data, 0, 0, 32, K, "copy", validation=True)
    return evaluate(net, model, b, src)


@pytest.mark.parametrize("recipe,learns", [("tiny_match", True), ("appendix reader", False)])
def test_the_recipe_learns_to_attend_to_the_copied_image(train_data: Path, recipe: str, learns: bool) -> None:
    """disc_att at tiny_match trained on the copy task for 100 iterations (about 10 s): on a held-out scene the
    source image's weight in the attention-mixture maps is more than 2x chance (0.60 measured with k = 5; its
    first layer's attention 0.66) and yaw beats uniform by more than 1.5 nats (4.13 against 5.89). The same
    sizes with the appendix's reader stay at chance (0.20, yaw 4.75): the test fails a recipe that cannot
    match."""
    sizes = PRESETS["tiny_match"] if learns else replace(PRESETS["tiny_match"], att_match=0)
    ev = _trained_on_copies(train_data, "disc_att", sizes, 100)
    assert (ev.mixture_mass > 2 / K) == learns, ev
    assert (ev.nll["yaw"] < uniform_nll()["yaw"] - 1.5) == learns, ev


def test_the_panorama_is_a_sum_over_the_context(train_data: Path) -> None:
    """disc's panorama (``rep_panorama``) is invariant to the context's order, as the appendix's summed
    representation is."""
    data = TrainData(train_data, val_scenes=1)
    b, _ = task_batch(data, 0, 0, 8, K, "copy", validation=True)
    torch.manual_seed(0)
    net = build("disc", PRESETS["tiny_match"]).double().eval()
    perm = torch.tensor([3, 0, 4, 1, 2])
    with torch.no_grad():
        a = net(b.context_images.double(), b.context_poses.double(), b.target_image.double())
        p = net(b.context_images[:, perm].double(), b.context_poses[:, perm].double(), b.target_image.double())
    for name in a:  # fp64 rounding, amplified by the centring's cancellation (untrained descriptors are nearly
        # equal), stays far below 1e-6 nats; an order-dependent panorama differs by 1e-2 or more
        assert torch.allclose(a[name], p[name], rtol=0, atol=1e-6), (name, (a[name] - p[name]).abs().max())


@pytest.mark.parametrize("panorama", [True, False])
def test_disc_with_the_panorama_learns_the_copy_task(train_data: Path, panorama: bool) -> None:
    """disc at tiny_match trained on the copy task for 100 iterations: with the panorama its yaw NLL beats uniform
    by more than 1.5 nats on a held-out scene (3.87 against 5.89 measured, the source image's weight 0.77 with
    k = 5); with the appendix's summed representation alone it does not (6.91)."""
    sizes = PRESETS["tiny_match"] if panorama else replace(PRESETS["tiny_match"], rep_panorama=0)
    ev = _trained_on_copies(train_data, "disc", sizes, 100)
    assert (ev.nll["yaw"] < uniform_nll()["yaw"] - 1.5) == panorama, ev


@pytest.mark.slow
@pytest.mark.parametrize("match", [True, False])
def test_gen_att_with_the_matching_reader_tells_the_copied_pose_apart(train_data: Path, match: bool) -> None:
    """gen_att at tiny_match trained on the copy task for 40 iterations (about 45 s): with the matching reader
    the target's ELBO at its own pose beats the ELBO at another context frame's pose in more than 80% of
    held-out targets, by more than 10 nats on average (0.91 and 21.5 measured; with the values projected to 16
    rather than 32 channels the share is 0.63, with 8 channels 0.53 and 1.2 nats); with the appendix's reader it
    stays at chance (0.41 and -0.4)."""
    sizes = PRESETS["tiny_match"] if match else replace(PRESETS["tiny_match"], gen_match=0)
    ev = _trained_on_copies(train_data, "gen_att", sizes, 40)
    assert (ev.nll["pose_acc"] > 0.8 and ev.nll["pose_gain"] > 10) == match, ev


@pytest.mark.slow
@pytest.mark.parametrize("bins", [True, False])
def test_gen_with_yaw_bins_tells_the_copied_pose_apart(train_data: Path, bins: bool) -> None:
    """gen at tiny_match trained on the copy task for 150 iterations (about 60 s): with the yaw bins
    (``gen_panorama``) the target's ELBO at its own pose beats the ELBO at another context frame's pose in more
    than 80% of held-out targets, by more than 10 nats on average (0.91 and 104 measured); with the summed
    representation alone it stays at chance (0.59 and -1.0; 0.66 and 3.2 with bins of the representation
    without the images' pixels)."""
    sizes = PRESETS["tiny_match"] if bins else replace(PRESETS["tiny_match"], gen_panorama=0)
    ev = _trained_on_copies(train_data, "gen", sizes, 150)
    assert (ev.nll["pose_acc"] > 0.8 and ev.nll["pose_gain"] > 10) == bins, ev
