"""PyTorch training examples as the paper draws them: k context frames and one target from one scene.

Each example is a dict of float tensors: ``context_images`` (k, 3, S, S) in [0, 1], ``context_poses``
(k, 7), ``target_image`` (3, S, S), ``target_pose`` (7,), with poses as the 7-vector (x, y, z, sin yaw,
cos yaw, sin pitch, cos pitch). By default (``frame="episode"``) positions are in the example's own frame,
the one the benchmark hands localizers (protocol v2, :func:`walker.labels.episode_frame`): relative to the
mean of the context positions, in units of ``EPISODE_POSITION_SCALE`` blocks; ``frame="scene"`` gives the
dataset's stored normalization instead. Which frames an example uses is a pure function of (seed, epoch,
index), so results do not depend on the number of DataLoader workers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mcloc.downscale import block_sums, to_float

from .labels import EPISODE_POSITION_SCALE, episode_frame, to_model_vector
from .reader import WalkDataset


def downscale(images: np.ndarray, size: int) -> torch.Tensor:
    """uint8 (n, H, W, 3) -> float (n, 3, size, size) in [0, 1]; the exact box average
    (:mod:`mcloc.downscale`, as the benchmark computes it) when H is a multiple of size."""
    h = images.shape[1]
    if h % size == 0:
        return torch.from_numpy(to_float(block_sums(np.asarray(images), size), h // size))
    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div_(255.0)
    return F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)


class ContextTargetDataset(torch.utils.data.Dataset):
    """One example per scene of ``split``: ``k`` context frames and 1 target, distinct, drawn at random."""

    def __init__(self, root: Path | str | WalkDataset, split: str = "train", k: int = 20, image_size: int = 32,
                 seed: int = 0, frame: str = "episode"):
        if frame not in ("episode", "scene"):
            raise ValueError(f"frame must be 'episode' or 'scene', got {frame!r}")
        self.frame = frame
        self.data = root if isinstance(root, WalkDataset) else WalkDataset(root)
        self.split, self.k, self.image_size, self.seed = split, int(k), int(image_size), int(seed)
        frames = self.data.config.frames
        if not 1 <= self.k < frames:
            raise ValueError(f"k must be in [1, {frames - 1}] for {frames}-frame scenes, got {k}")
        if self.image_size < 1:
            raise ValueError(f"image_size must be >= 1, got {image_size}")
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Draw different frames in each epoch (still deterministic)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.data.num_scenes(self.split)

    def frames_for(self, i: int) -> np.ndarray:
        """The k + 1 frame indices of example ``i`` (the last is the target)."""
        rng = np.random.default_rng([self.seed, self.epoch, i])
        return rng.choice(self.data.config.frames, size=self.k + 1, replace=False)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not 0 <= i < len(self):
            raise IndexError(i)
        idx = self.frames_for(i)
        sc = self.data.scene(self.split, i, frames=idx)
        imgs = downscale(sc.images, self.image_size)
        p = episode_frame(sc.poses_raw, self.k, EPISODE_POSITION_SCALE) if self.frame == "episode" else sc.poses
        poses = torch.from_numpy(to_model_vector(np.asarray(p, dtype=np.float32)))
        return {"context_images": imgs[:-1], "context_poses": poses[:-1], "target_image": imgs[-1],
                "target_pose": poses[-1], "scene": torch.tensor(sc.index)}
