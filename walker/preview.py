"""A picture of one generated sequence: its frames beside a top-down map of the walk (the paper's Figure 1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mcloc.errors import McLocError
from mcloc.files import claim_figure, save_figure
from worldgen import blocks as B
from worldgen.textures import ATLAS_TILES, TILE, TILE_INDEX, atlas

from .reader import WalkDataset


def _block_colours() -> np.ndarray:
    """Mean RGB of each block's top texture tile (biome tint ignored; grass is drawn green)."""
    at = np.asarray(atlas(), dtype=np.float64)
    cols = np.zeros((len(B.BLOCKS), 3))
    for b in B.BLOCKS:
        tile = b.top or b.side
        if not tile:
            continue
        k = TILE_INDEX[tile]
        r, c = divmod(k, ATLAS_TILES)
        t = at[r * TILE:(r + 1) * TILE, c * TILE:(c + 1) * TILE]
        a = t[..., 3:4] / 255.0
        cols[b.id] = (t[..., :3] * a).sum((0, 1)) / max(a.sum(), 1e-6)
    cols[B.ID["grass"]] = (95, 160, 60)
    for name in ("oak_leaves", "birch_leaves"):
        cols[B.ID[name]] = (60, 120, 40)
    cols[B.ID["water"]] = (50, 90, 200)
    return cols / 255.0


def top_down_map(world: object, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """RGB float map (x1-x0, y1-y0, 3) of the highest non-air block of each column, shaded by height."""
    vox, _ = world.voxels(x0, y0, x1, y1)  # type: ignore[attr-defined]
    nonair = vox != B.AIR
    top = vox.shape[2] - 1 - np.argmax(nonair[:, :, ::-1], axis=2)
    ids = np.take_along_axis(vox, top[..., None], axis=2)[..., 0]
    rgb = _block_colours()[ids]
    shade = 0.75 + 0.25 * (top - top.min()) / max(1, np.ptp(top))
    return np.clip(rgb * shade[..., None], 0, 1)


def preview(data: Path | str, out: Path | str, split: str = "train", scene: int = 0, frames: int = 20) -> Path:
    """Write a PNG of scene ``scene`` of ``split``: ``frames`` evenly spaced frames and the trajectory map."""
    claim_figure(out)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds = WalkDataset(data)
    if not 0 <= scene < ds.num_scenes(split):
        raise McLocError(f"--scene {scene}: the {split} split has scenes 0..{ds.num_scenes(split) - 1}")
    if frames < 1:
        raise McLocError(f"--frames must be >= 1, got {frames}")
    n = ds.config.frames
    idx = np.unique(np.linspace(0, n - 1, min(frames, n)).round().astype(int))
    sc = ds.scene(split, scene)
    world = ds.world(split, scene)
    p = sc.poses_raw
    margin = 12
    x0, y0 = int(np.floor(p[:, 0].min())) - margin, int(np.floor(p[:, 1].min())) - margin
    x1, y1 = int(np.ceil(p[:, 0].max())) + margin, int(np.ceil(p[:, 1].max())) + margin
    m = top_down_map(world, x0, y0, x1, y1)
    cols = int(np.ceil(np.sqrt(len(idx))))
    rows = int(np.ceil(len(idx) / cols))
    fig = plt.figure(figsize=(cols * 1.3 + 7.5, max(rows * 1.3, 5.5)), dpi=110)
    gs = fig.add_gridspec(rows, cols + 6)
    for k, fi in enumerate(idx):
        ax = fig.add_subplot(gs[k // cols, k % cols])
        ax.imshow(sc.images[fi], interpolation="nearest")
        ax.set_title(f"{fi}", fontsize=7)
        ax.axis("off")
    ax = fig.add_subplot(gs[:, cols + 1:])
    # map[i, j] is column (x0 + i, y0 + j): show x to the right and y up.
    ax.imshow(m.transpose(1, 0, 2), origin="lower", extent=(x0, x1, y0, y1), interpolation="nearest")
    ax.plot(p[:, 0], p[:, 1], "-", color="white", lw=1.2)
    d = 1.5
    yaw = np.radians(p[:, 3])
    ax.quiver(p[idx, 0], p[idx, 1], d * np.cos(yaw[idx]), d * np.sin(yaw[idx]), color="magenta", scale=1,
              scale_units="xy", angles="xy", width=0.004)
    for fi in idx:
        ax.annotate(str(fi), (p[fi, 0], p[fi, 1]), fontsize=6, color="yellow")
    ax.plot(p[0, 0], p[0, 1], "o", color="lime", ms=6, label="start")
    ax.plot(p[-1, 0], p[-1, 1], "s", color="red", ms=6, label="end")
    ax.set_xlabel("x (blocks)")
    ax.set_ylabel("y (blocks)")
    ax.legend(loc="upper right", fontsize=7)
    meta = sc.meta
    fig.suptitle(f"{split} scene {scene} (dataset index {sc.index}): world seed {meta['world_seed']}, "
                 f"{meta['biome']}, {meta['lighting']}", fontsize=9)
    out = save_figure(fig, out)
    plt.close(fig)
    ds.close()
    return out
