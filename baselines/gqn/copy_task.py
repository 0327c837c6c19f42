"""The matching diagnostic: the copy task (each target replaced by one of its own context frames, image and pose)
and the near-copy task (the target is a frame 1-3 steps from one context frame along the walk). A model that can
match the target against the context solves the copy task quickly; one that cannot stays at the maps' uniform
NLL on yaw. ``perf/copy_task.py`` trains on it and logs what :func:`evaluate` measures: per-map NLL and, for the
attention models, the attention mass on the source frame and the attention entropy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from benchmark.belief import COMPONENTS, SHAPES

from .data import Batch, TrainData
from .presets import GENERATIVE
from .train import losses

TASKS = ("copy", "near")
NEAR_STEPS = 3          # the near-copy target is 1..NEAR_STEPS frames from its source frame


def task_frames(frames: np.ndarray, n_frames: int, task: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Rows of (k context frames, target) with the target replaced for ``task``, and each row's source: the
    index (0..k-1) of the context frame the target copies (``copy``) or lies 1..3 steps from (``near``)."""
    if task not in TASKS:
        raise ValueError(f"task must be one of {', '.join(TASKS)}, got {task!r}")
    out = frames.copy()
    b, k = frames.shape[0], frames.shape[1] - 1
    src = rng.integers(0, k, b)
    chosen = frames[np.arange(b), src]
    if task == "copy":
        out[:, -1] = chosen
    else:
        step = rng.integers(1, NEAR_STEPS + 1, b) * rng.choice([-1, 1], b)
        t = chosen + step
        t = np.where((t < 0) | (t >= n_frames), chosen - step, t)    # stay inside the walk
        out[:, -1] = t
    return out, src


def task_batch(data: TrainData, seed: int, iteration: int, size: int, k: int, task: str,
               validation: bool = False) -> tuple[Batch, np.ndarray]:
    """Batch ``iteration`` of the run with ``seed``, its targets replaced for ``task``; and the sources."""
    b = data.batch(seed, iteration, size, k, validation=validation)
    rng = np.random.default_rng([seed, 7 + int(validation), iteration])
    frames, src = task_frames(b.frames, data.frames, task, rng)
    return data.examples(b.scenes, frames), src


@dataclass
class Evaluation:
    nll: dict[str, float]                 # per map (discriminative) or recon / kl (generative), mean over targets
    source_mass: float | None             # attention on the source frame's patches, mean over layers and targets
    layer_mass: list[float] | None        # the same per layer
    mixture_mass: float | None            # the source frame's weight in the attention-mixture maps (att_mixture)
    entropy: list[float] | None           # attention entropy per layer (nats; uniform: log N)
    chance: float                         # 1 / k: the source mass of uniform attention


def _holder(model: str, net: Any) -> Any:
    if model == "gen_att":
        return net.draw
    if model == "disc_att":
        return net.loc
    if model == "disc" and net.panorama is not None:
        return net          # records each context image's weight in the panorama's match (B, k)
    return None


def evaluate(net: Any, model: str, batch: Batch, src: np.ndarray, sigma: float = 0.3) -> Evaluation:
    """What the diagnostic logs for one batch (no gradients; the generative NLL at posterior means)."""
    k = batch.context_images.shape[1]
    holder = _holder(model, net)
    if holder is not None:
        holder.record = []
    was = net.training
    net.eval()
    try:
        with torch.no_grad():
            _, stats = losses(net, model, batch, sigma, False)
        weights = [] if holder is None else [w.float() for w in holder.record]
    finally:
        if holder is not None:
            holder.record = None
        net.train(was)
    if model in GENERATIVE:
        nll = {"recon": stats["recon"], "kl": stats["kl"], **pose_discrimination(net, batch, src, sigma)}
    else:
        nll = {c: stats[f"nll_{c}"] for c in COMPONENTS}
    if not weights:
        return Evaluation(nll, None, None, None, None, 1.0 / k)
    b = batch.context_images.shape[0]
    masses, entropies = [], []
    for w in weights:
        w = w.reshape(b, -1 if w.dim() > 2 else 1, w.shape[-1])   # (B, queries, N)
        per_image = w.reshape(b, w.shape[1], k, -1).sum(-1)      # (B, queries, k)
        masses.append(float(per_image[torch.arange(b), :, torch.from_numpy(src)].mean()))
        ent = -(w * torch.log(w.clamp_min(1e-30))).sum(-1)
        entropies.append(float(ent.mean()))
    mixture = getattr(getattr(net, "loc", None), "mixture", None)
    mixed = None
    if mixture is not None:
        share = torch.softmax(mixture.layer_logit.detach().float(), 0).numpy()
        mixed = float(np.dot(share, masses))
    elif model == "disc":
        mixed = masses[0]     # the panorama's image weights are the mixture's
    return Evaluation(nll, float(np.mean(masses)), masses, mixed, entropies, 1.0 / k)


def pose_discrimination(net: Any, batch: Batch, src: np.ndarray, sigma: float) -> dict[str, float]:
    """What a generative localizer needs: how much higher the target's ELBO (posterior means) is at its own pose
    than at another context frame's (the next one after its source), in nats (``pose_gain``, mean over targets),
    and how often it is higher (``pose_acc``; chance 0.5)."""
    b, k = batch.context_images.shape[:2]
    other = batch.context_poses[torch.arange(b), torch.from_numpy((src + 1) % k)]
    was = net.training
    net.eval()
    try:
        with torch.no_grad():
            p = net.prepare(batch.context_images, batch.context_poses, batch.target_image)
            elbo = []
            for q in (batch.target_pose, other):
                ll, kl = net.elbo_terms(p, q, batch.target_image, sigma)
                elbo.append(ll - kl.sum(1))
    finally:
        net.train(was)
    gain = (elbo[0] - elbo[1]).float()
    return {"pose_gain": float(gain.mean()), "pose_acc": float((gain > 0).float().mean())}


def uniform_nll() -> dict[str, float]:
    """Each map's NLL under a uniform belief (what a model that learned nothing scores)."""
    return {c: math.log(math.prod(shape)) for c, shape in SHAPES.items()}
