"""The paper's Figure 3 (generated views at held-out poses), Figure 5 (attention over the context) and the
training curves, drawn from trained checkpoints on a dataset's test split (``mcloc-train sample``,
``mcloc-train attention``, ``mcloc-train curves``). Episodes are the benchmark's own (protocol seed 0, in the
episode frame), so the figures show what the benchmark scores.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmark.episodes import EpisodeSource
from benchmark.harness import make_localizer
from mcloc.errors import McLocError
from mcloc.files import save_figure
from walker.labels import to_model_vector

from . import checkpoint
from .nets.attention import PATCH, STRIDE
from .presets import SHIPPED
from .runlog import RunLogError, read_log


def trained_network(name: str, ck: Path | None) -> Any:
    """The network of plugin ``name`` with the weights of ``ck`` (its preset from the checkpoint), or the
    bundled ones (at the plugin's default preset)."""
    preset = checkpoint.load(ck, name)["config"]["preset"] if ck is not None else SHIPPED[name]
    return make_localizer(name, {"precision": "fp32", "preset": preset}, "cpu", ck).net


def _episodes(data: Path, k: int, scenes: int, seed: int = 0) -> tuple[Any, np.ndarray, list[Any]]:
    if scenes < 1:
        raise McLocError(f"--scenes must be >= 1, got {scenes}")
    src = EpisodeSource(data)
    specs = [s for s in src.specs((k,), seed) if s.k == k][:scenes]
    return src.batch(specs), src.poses(specs), specs


def _hwc(img: np.ndarray) -> np.ndarray:
    return np.clip(np.transpose(img, (1, 2, 0)), 0, 1)


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, out: Path) -> Path:
    fig.tight_layout()
    try:
        return save_figure(fig, out)
    finally:
        plt.close(fig)


def samples_figure(models: dict[str, Path | None], data: Path, out: Path, scenes: int = 4, k: int = 20,
                   shown: int = 4, samples: int = 2, seed: int = 0) -> Path:
    """Figure 3: per test scene, ``shown`` of its k context images, the held-out target, and ``samples`` views
    each generative model draws from its prior at the target's pose (seeded)."""
    batch, poses, specs = _episodes(data, k, scenes)
    shown = min(shown, k)
    ci = torch.from_numpy(np.array(batch.context_images))
    cp = torch.from_numpy(batch.context_poses7())
    q7 = torch.from_numpy(to_model_vector(poses[:, -1].astype(np.float32)))
    drawn = {}
    for name, ck in models.items():
        net = trained_network(name, ck)
        g = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            img = net.sample(ci, cp, q7.repeat_interleave(samples, 0), samples, noise=True, generator=g)
        drawn[name] = img.float().clamp(0, 1).reshape(len(specs), samples, *img.shape[1:]).numpy()
    cols = shown + 1 + samples * len(models)
    plt = _plt()
    fig, axes = plt.subplots(len(specs), cols, figsize=(1.3 * cols, 1.45 * len(specs)), dpi=110, squeeze=False)
    for r, s in enumerate(specs):
        panels = [(_hwc(batch.context_images[r, j]), f"context {j + 1}") for j in range(shown)]
        panels.append((_hwc(batch.target_images[r]), "truth"))
        for name in models:
            panels += [(_hwc(drawn[name][r, j]), f"{name} #{j + 1}") for j in range(samples)]
        for c, (im, title) in enumerate(panels):
            ax = axes[r, c]
            ax.imshow(im, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(title, fontsize=7)
        axes[r, 0].set_ylabel(f"scene {s.scene}", fontsize=7)
    fig.suptitle(f"samples at held-out poses (k = {k}; test scenes, protocol episodes)", fontsize=9)
    return _save(plt, fig, out)


def layer_weights(name: str, net: Any, batch: Any, target7: torch.Tensor) -> torch.Tensor:
    """Each attention layer's weights over the context patches, (L, B, k, G, G), each layer summing to 1 per
    episode. A reader with one query per target location (``gen_match``) counts the mean over its queries.
    ``gen_att``: while drawing the target at its true pose from the prior (as at sampling); ``disc_att``: while
    localizing the target."""
    ci = torch.from_numpy(np.array(batch.context_images))
    cp = torch.from_numpy(batch.context_poses7())
    b, k, _, size, _ = ci.shape
    grid = size // STRIDE
    holder = net.draw if name == "gen_att" else net.loc
    holder.record = []
    try:
        with torch.no_grad():
            if name == "gen_att":
                net.sample(ci, cp, target7, 1, noise=False)
            else:
                net(ci, cp, torch.from_numpy(np.array(batch.target_images)))
        n = k * grid * grid  # a layer's weights: (B, N), or (B, queries, N) for gen_att's matching reader
        return torch.stack([x.float().reshape(b, -1, n).mean(1) for x in holder.record]).reshape(-1, b, k, grid, grid)
    finally:
        holder.record = None


def attention_maps(name: str, net: Any, batch: Any, target7: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Attention weights summed over layers (:func:`layer_weights`): per context pixel (B, k, S, S), the mean
    weight of the patches covering it (so uniform attention gives a uniform map), and per context image (B, k),
    the total weight of its patches."""
    w = layer_weights(name, net, batch, target7).sum(0).numpy()   # (B, k, G, G)
    b, k, grid, _ = w.shape
    size = grid * STRIDE
    heat = np.zeros((b, k, size + 4, size + 4))
    cover = np.zeros((size + 4, size + 4))
    for r in range(grid):
        for c in range(grid):
            heat[:, :, r * STRIDE:r * STRIDE + PATCH, c * STRIDE:c * STRIDE + PATCH] += w[:, :, r, c, None, None]
            cover[r * STRIDE:r * STRIDE + PATCH, c * STRIDE:c * STRIDE + PATCH] += 1
    return (heat / cover)[:, :, 2:-2, 2:-2], w.sum((2, 3))


def attention_figure(models: dict[str, Path | None], data: Path, out: Path, scenes: int = 2, k: int = 20,
                     shown: int = 8) -> Path:
    """Figure 5: per scene and model, the target, the ``shown`` context images that receive the most attention
    (summed over layers) with it as a red overlay, and the x, y trajectory of context (dot size: attention) and
    target."""
    batch, poses, specs = _episodes(data, k, scenes)
    shown = min(shown, k)
    t7 = torch.from_numpy(to_model_vector(poses[:, -1].astype(np.float32)))
    maps = {name: attention_maps(name, trained_network(name, ck), batch, t7) for name, ck in models.items()}
    rows = [(r, name) for r in range(len(specs)) for name in models]
    cols = shown + 2
    plt = _plt()
    fig, axes = plt.subplots(len(rows), cols, figsize=(1.35 * cols, 1.5 * len(rows)), dpi=110, squeeze=False)
    for i, (r, name) in enumerate(rows):
        heat, mass = maps[name][0][r], maps[name][1][r]
        order = np.argsort(-mass)[:shown]
        ax = axes[i, 0]
        ax.imshow(_hwc(batch.target_images[r]), interpolation="nearest")
        ax.set_title("target", fontsize=7)
        ax.set_ylabel(f"{name}\nscene {specs[r].scene}", fontsize=7)
        top = heat.max() or 1.0
        for c, j in enumerate(order):
            img = _hwc(batch.context_images[r, j])
            a = 0.75 * (heat[j] / top)[..., None]
            img = img * (1 - a) + a * np.array([1.0, 0.0, 0.0])
            ax = axes[i, c + 1]
            ax.imshow(np.clip(img, 0, 1), interpolation="nearest")
            ax.set_title(f"ctx {j + 1}: {mass[j] / mass.sum():.0%}", fontsize=6)
        ax = axes[i, -1]
        ctx, tgt = poses[r, :-1], poses[r, -1]
        ax.plot(ctx[:, 0], ctx[:, 1], "-", color="0.7", lw=0.5)
        ax.scatter(ctx[:, 0], ctx[:, 1], s=4 + 120 * mass / mass.max(), c="red", alpha=0.7)
        ax.plot(tgt[0], tgt[1], "+", color="green", ms=9, mew=2)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title("x, y (+ target)", fontsize=7)
        for a in axes[i, :-1]:
            a.set_xticks([])
            a.set_yticks([])
        ax.tick_params(labelsize=5)
    fig.suptitle(f"attention summed over layers (k = {k}); % = share of the attention", fontsize=9)
    return _save(plt, fig, out)


def curves_figure(runs: list[Path], out: Path, smooth: int = 20) -> Path:
    """Training curves of run folders, generative runs on the left, discriminative ones on the right: the loss
    (training, smoothed over ``smooth`` logged iterations, and validation), and below it the KL per DRAW layer
    or the NLL per map. One colour per run above and per layer or map below; a run's line style tells the
    runs apart below. The bits-per-dimension axis spans the values after the sigma annealing (before it
    the likelihood's scale is another one)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), dpi=100)
    styles = ["-", "--", ":", "-."]
    seen = {True: 0, False: 0}
    settled: list[float] = []
    for run in runs:
        rows = read_log(run)
        if not rows:
            continue
        need = ("bits_per_dim", "sigma") if "kl" in rows[0] else ("loss",)
        lacking = next((k for k in need if any(k not in r for r in rows)), None)
        if lacking is not None:
            raise RunLogError(f"{Path(run) / 'log.jsonl'}: a record lacks {lacking!r}; not a log this figure reads")
        label = Path(run).name
        it = np.array([r["iteration"] for r in rows])
        gen = "kl" in rows[0]
        col = 0 if gen else 1
        style = styles[seen[gen] % len(styles)]
        seen[gen] += 1
        y = np.array([r["bits_per_dim"] if gen else r["loss"] for r in rows])
        n = max(1, min(smooth, len(y)))
        ys = np.convolve(y, np.ones(n) / n, mode="valid")
        line, = axes[0, col].plot(it[n - 1:], ys, lw=1, label=f"{label} (train)")
        val = [(r["iteration"], r["val_bits_per_dim"] if gen else r["val_loss"]) for r in rows if "val_loss" in r]
        if val:
            axes[0, col].plot(*zip(*val, strict=True), "o--", color=line.get_color(), ms=3, lw=0.8,
                              label=f"{label} (val)")
        if gen:  # smoothed values whose whole window is past the annealing, and validation values there
            first = next(i for i, r in enumerate(rows) if r["sigma"] == rows[-1]["sigma"])
            settled += list(ys[first:]) + [v for i, v in val if i >= rows[first]["iteration"]]
        keys = sorted(k for k in rows[0] if (k.startswith("kl_") if gen else k.startswith("nll_")))
        for j, key in enumerate(keys):
            v = np.convolve([r[key] for r in rows], np.ones(n) / n, mode="valid")
            axes[1, col].plot(it[n - 1:], v, style, color=f"C{j}", lw=1, label=f"{label} {key}")
    settled = [v for v in settled if np.isfinite(v)]  # a diverged run's NaN stays off the axis limits
    if settled:
        lo, hi = min(settled), max(settled)
        pad = 0.1 * (hi - lo) + 1e-4
        axes[0, 0].set_ylim(lo - pad, hi + pad)
    axes[0, 0].set_title("generative: bits per dimension (after the sigma annealing)")
    axes[0, 1].set_title("discriminative: NLL (nats, sum of the 4 maps)")
    axes[1, 0].set_title("generative: KL per DRAW layer (nats)")
    axes[1, 1].set_title("discriminative: NLL per map (nats)")
    for ax in axes.flat:
        ax.set_xlabel("iteration")
        if ax.has_data():
            ax.legend(fontsize=6, ncol=2)
    return _save(plt, fig, out)
