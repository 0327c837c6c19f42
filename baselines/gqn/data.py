"""Training batches from a one-off 32 x 32 cache of the train split, in the episode frame the benchmark uses.

The cache is the benchmark's own (:func:`walker.checks.split_cache`: exact uint16 block sums, memory-mapped,
built once per dataset fingerprint), so training images are bit-identical to the images the benchmark hands a
plugin. A batch is a pure function of (seed, iteration): which scenes and frames it holds does not depend on
earlier batches, the number of processes or a resume. The last ``val_scenes`` scenes of the train split are held
back for the validation loss; the test split is never read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mcloc.downscale import to_float
from mcloc.errors import McLocError
from walker.checks import dataset_fingerprint, split_cache, verify_split
from walker.labels import EPISODE_POSITION_SCALE, episode_frame, to_model_vector
from walker.reader import WalkDataset

from .models import cell_targets


class DataError(McLocError, ValueError):
    """The dataset cannot serve training batches (the message says why)."""


@dataclass
class Batch:
    context_images: torch.Tensor   # (B, k, 3, S, S) float32 in [0, 1]
    context_poses: torch.Tensor    # (B, k, 7)
    target_image: torch.Tensor     # (B, 3, S, S)
    target_pose: torch.Tensor      # (B, 7)
    target_cells: torch.Tensor     # (B, 4) int64: flat xy, z, yaw, pitch cells
    scenes: np.ndarray
    frames: np.ndarray             # (B, k + 1), the target last
    poses5: np.ndarray             # (B, k + 1, 5) float64 in the episode frame, the target last

    def slice(self, lo: int, hi: int) -> Batch:
        return Batch(self.context_images[lo:hi], self.context_poses[lo:hi], self.target_image[lo:hi],
                     self.target_pose[lo:hi], self.target_cells[lo:hi], self.scenes[lo:hi], self.frames[lo:hi],
                     self.poses5[lo:hi])

    def to(self, device: torch.device | str, dtype: torch.dtype = torch.float32) -> Batch:
        """On ``device``, the images and poses as ``dtype`` (the cells stay int64)."""
        t = [x.to(device, dtype) for x in (self.context_images, self.context_poses, self.target_image, self.target_pose)]
        return Batch(*t, self.target_cells.to(device), self.scenes, self.frames, self.poses5)


DEFAULT_VAL_SCENES = 100  # train scenes held back for validation, or half the split where it is smaller


class TrainData:
    """Batches of k context frames and 1 target, each from a random scene of the train split."""

    def __init__(self, root: Path | str, image_size: int = 32, val_scenes: int | None = None, split: str = "train"):
        root = Path(root)
        if not (root / "manifest.json").exists():
            raise DataError(f"--data {root}: not a dataset folder (no manifest.json); make one with mcloc-gen")
        self.data = WalkDataset(root)
        self.fingerprint = dataset_fingerprint(root)
        self.content_fingerprint: str | None = self.data.manifest.get("content_fingerprint")
        n = self.data.num_scenes(split)
        if n < 2:
            raise DataError(f"--data {root}: the {split} split has {n} scene(s); training needs at least 2")
        if self.data.config.size % image_size:
            raise DataError(f"image size {image_size} does not divide the dataset's {self.data.config.size}")
        verify_split(self.data, split)
        if val_scenes is None:  # the default fits the data it is given; only an explicit number is refused
            val_scenes = min(DEFAULT_VAL_SCENES, n // 2)
        if not 1 <= int(val_scenes) <= n // 2:
            raise DataError(f"--val-scenes {val_scenes}: the {split} split of {root} has {n} scenes, so from 1 to "
                            f"{n // 2} can be held back for validation")
        self.val_scenes = int(val_scenes)
        self.n_train = n - self.val_scenes
        self.frames = self.data.config.frames
        self.factor = self.data.config.size // image_size
        self.sums = split_cache(self.data, self.fingerprint, split, image_size)
        self.raw = self.data.split_poses(split, raw=True).astype(np.float64)

    def batch(self, seed: int, iteration: int, size: int, k: int, validation: bool = False) -> Batch:
        """Batch ``iteration`` of the run with ``seed`` (train scenes), or validation batch ``iteration``."""
        if not 1 <= k < self.frames:
            raise DataError(f"context size {k} needs 1 <= k < {self.frames}")
        rng = np.random.default_rng([seed, 1 if validation else 0, iteration])
        lo, n = (self.n_train, self.val_scenes) if validation else (0, self.n_train)
        scenes = lo + rng.integers(0, n, size)
        frames = np.argsort(rng.random((size, self.frames)), axis=1)[:, :k + 1]
        return self.examples(scenes, frames)

    def examples(self, scenes: np.ndarray, frames: np.ndarray) -> Batch:
        """The examples of given scenes (B,) and frames (B, k + 1), the last frame of each row the target."""
        k = frames.shape[1] - 1
        imgs = torch.from_numpy(to_float(np.asarray(self.sums[scenes[:, None], frames]), self.factor))
        p5 = episode_frame(self.raw[scenes[:, None], frames], k, EPISODE_POSITION_SCALE)
        p7 = torch.from_numpy(to_model_vector(p5.astype(np.float32)))
        cells = torch.from_numpy(cell_targets(p5[:, -1]))
        return Batch(imgs[:, :-1], p7[:, :-1], imgs[:, -1], p7[:, -1], cells, scenes, frames, p5)
