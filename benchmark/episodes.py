"""The localization protocol: which episodes are scored, derived from (dataset, protocol version, seed).

Protocol ``mcloc-loc-v1``: for each context size k and each test scene i (in order), the frames are
``numpy.random.default_rng([seed, k, i]).choice(frames, k + 1, replace=False)``; the first k are the context,
the last is the target. Images are downscaled to ``image_size`` (32, as in the paper) by box averaging
(through a one-off cache of the split, :mod:`benchmark.cache`).
Poses given to localizers are the dataset's normalized poses (x, y, z normalized; yaw, pitch in degrees).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

PROTOCOL = "mcloc-loc-v1"
DEFAULT_CONTEXTS = (5, 10, 20)
DEFAULT_SEED = 0
DEFAULT_IMAGE_SIZE = 32


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: a test scene, its context frames and its target frame."""

    k: int
    scene: int            # index within the test split
    context: tuple[int, ...]
    target: int

    def key(self) -> str:
        return f"k{self.k}-s{self.scene}"


def episode_specs(n_scenes: int, frames: int, contexts: tuple[int, ...] = DEFAULT_CONTEXTS,
                  seed: int = DEFAULT_SEED, episodes: int | None = None) -> list[EpisodeSpec]:
    """All episodes of the protocol (the first ``episodes`` scenes per context size if given)."""
    out = []
    n = n_scenes if episodes is None else min(episodes, n_scenes)
    for k in contexts:
        if not 1 <= k < frames:
            raise ValueError(f"context size {k} needs 1 <= k < {frames} frames per scene")
        for i in range(n):
            idx = np.random.default_rng([seed, k, i]).choice(frames, size=k + 1, replace=False)
            out.append(EpisodeSpec(k=k, scene=i, context=tuple(idx[:-1].tolist()), target=int(idx[-1])))
    return out


@dataclass
class EpisodeBatch:
    """What a localizer sees for a batch of episodes with the same context size k.

    ``context_images`` (B, k, 3, S, S) and ``target_images`` (B, 3, S, S) are float32 in [0, 1];
    ``context_poses`` (B, k, 5) are normalized poses (x, y, z, yaw deg, pitch deg).
    """

    context_images: np.ndarray
    context_poses: np.ndarray
    target_images: np.ndarray
    specs: list[EpisodeSpec] = field(default_factory=list)

    @property
    def size(self) -> int:
        return int(self.target_images.shape[0])

    @property
    def k(self) -> int:
        return int(self.context_images.shape[1])

    def context_poses7(self) -> np.ndarray:
        """Context poses as the models' 7-vector (x, y, z, sin yaw, cos yaw, sin pitch, cos pitch)."""
        from walker.labels import to_model_vector

        return to_model_vector(self.context_poses.astype(np.float32))

    def subset(self, idx: list[int]) -> EpisodeBatch:
        return EpisodeBatch(self.context_images[idx], self.context_poses[idx], self.target_images[idx],
                            [self.specs[i] for i in idx])


def dataset_fingerprint(root: Path | str) -> str:
    """A short hash of the dataset's manifest checksums: results name the exact data they were scored on."""
    man = json.loads((Path(root) / "manifest.json").read_text())
    h = hashlib.sha256("".join(s["sha256"] for s in man["shards"]).encode())
    return h.hexdigest()[:16]


class EpisodeSource:
    """Loads episodes from a dataset's split (the test split for the benchmark)."""

    def __init__(self, root: Path | str, image_size: int = DEFAULT_IMAGE_SIZE, split: str = "test",
                 use_cache: bool = True):
        from walker.reader import WalkDataset

        self.root = Path(root)
        self.data = WalkDataset(root)
        self.split = split
        self.image_size = int(image_size)
        self.frames = self.data.config.frames
        self.n_scenes = self.data.num_scenes(split)
        if self.n_scenes == 0:
            raise ValueError(f"{root} has no {split} scenes")
        if self.image_size < 1 or self.image_size > self.data.config.size:
            raise ValueError(f"image size must be in [1, {self.data.config.size}], got {image_size}")
        self.fingerprint = dataset_fingerprint(root)
        self.use_cache = use_cache
        self._cache: np.ndarray | None = None
        self._poses = self.data.split_poses(split).astype(np.float64)

    def specs(self, contexts: tuple[int, ...] = DEFAULT_CONTEXTS, seed: int = DEFAULT_SEED,
              episodes: int | None = None) -> list[EpisodeSpec]:
        return episode_specs(self.n_scenes, self.frames, contexts, seed, episodes)

    def _images(self, scenes: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """float32 images (B, n - 1, 3, S, S) and (B, 3, S, S) of ``frames`` (B, n) of ``scenes`` (B,): all but
        the last frame of each row, and the last."""
        from .cache import split_cache, to_float

        size, full = self.image_size, self.data.config.size
        if self.use_cache and full % size == 0:
            if self._cache is None:
                self._cache = split_cache(self.data, self.fingerprint, self.split, size)
            sums = np.asarray(self._cache[scenes[:, None], frames])
            return to_float(sums[:, :-1], full // size), to_float(sums[:, -1], full // size)
        from walker.torch_data import downscale  # imports torch: only off the cached path

        imgs = np.stack([downscale(self.data.scene(self.split, int(s), frames=f).images, size).numpy()
                         for s, f in zip(scenes, frames, strict=True)])
        return np.ascontiguousarray(imgs[:, :-1]), np.ascontiguousarray(imgs[:, -1])

    def load(self, specs: list[EpisodeSpec]) -> tuple[EpisodeBatch, np.ndarray]:
        """The batch for ``specs`` (same k) and the targets' true normalized poses (B, 5)."""
        scenes = np.array([s.scene for s in specs], dtype=np.int64)
        frames = np.array([[*s.context, s.target] for s in specs], dtype=np.int64)  # (B, k + 1); raises if k differ
        context, target = self._images(scenes, frames)
        poses = self._poses[scenes[:, None], frames]
        c = np.ascontiguousarray
        return EpisodeBatch(context, c(poses[:, :-1]), target, list(specs)), c(poses[:, -1])

    def describe(self) -> dict[str, Any]:
        return {"root": str(self.root), "fingerprint": self.fingerprint, "split": self.split,
                "scenes": self.n_scenes, "frames_per_scene": self.frames, "image_size": self.image_size,
                "position_scale": self.data.position_scale}
