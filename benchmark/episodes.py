"""The localization protocol: which episodes are scored, and what a localizer sees of each.

Protocol ``mcloc-loc-v2`` (docs/benchmark.md): for each context size k and each test scene i (in order), the
frames are ``numpy.random.default_rng([seed, k, i]).choice(frames, k + 1, replace=False)``; the first k are
the context, the last is the target. Images are box-averaged to ``image_size`` (32, as in the paper). Poses
are expressed in the episode's own frame (:func:`walker.labels.episode_frame`): positions relative to the
mean of the context positions, divided by :data:`POSITION_SCALE` blocks; yaw and pitch in degrees.
A localizer receives an :class:`EpisodeBatch`: images, context poses and opaque episode keys, read-only.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mcloc.downscale import to_float
from mcloc.errors import McLocError
from walker.checks import dataset_fingerprint, split_cache, verify_split
from walker.labels import EPISODE_POSITION_SCALE, episode_frame, to_model_vector
from walker.reader import WalkDataset

PROTOCOL = "mcloc-loc-v2"


class EpisodeError(McLocError, ValueError):
    """The episodes cannot be drawn from this data (no scenes, a bad size or context size)."""

POSITION_SCALE = EPISODE_POSITION_SCALE  # blocks per normalized unit in the episode frame
DEFAULT_CONTEXTS = (5, 10, 20)
DEFAULT_SEED = 0
DEFAULT_IMAGE_SIZE = 32


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: a test scene, its context frames and its target frame (the harness's, never a plugin's)."""

    k: int
    scene: int            # index within the test split
    context: tuple[int, ...]
    target: int

    def key(self) -> str:
        return episode_key(self.k, self.scene)


def episode_key(k: int, scene: int) -> str:
    """The episode's opaque key, the one thing a plugin learns about which episode it sees."""
    return f"k{k}-s{scene}"


def episode_specs(n_scenes: int, frames: int, contexts: tuple[int, ...] = DEFAULT_CONTEXTS,
                  seed: int = DEFAULT_SEED, episodes: int | None = None) -> list[EpisodeSpec]:
    """All episodes of the protocol (the first ``episodes`` scenes per context size if given)."""
    out = []
    n = n_scenes if episodes is None else min(episodes, n_scenes)
    for k in contexts:
        if not 1 <= k < frames:
            raise EpisodeError(f"context size {k} needs 1 <= k < {frames} frames per scene")
        for i in range(n):
            idx = np.random.default_rng([seed, k, i]).choice(frames, size=k + 1, replace=False)
            out.append(EpisodeSpec(k=k, scene=i, context=tuple(idx[:-1].tolist()), target=int(idx[-1])))
    return out


def read_only(a: np.ndarray) -> np.ndarray:
    """A read-only view of a copy of ``a``: a write raises instead of changing the harness's data."""
    return owned_read_only(np.array(a, copy=True))


def owned_read_only(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` over ``a`` made read-only, without a copy: for an array no one else holds."""
    a.flags.writeable = False
    v = a.view()
    v.flags.writeable = False
    return v


@dataclass(frozen=True)
class EpisodeBatch:
    """What a localizer sees for a batch of episodes with the same context size k (all arrays read-only).

    ``context_images`` (B, k, 3, S, S) and ``target_images`` (B, 3, S, S) are float32 in [0, 1];
    ``context_poses`` (B, k, 5) are x, y, z in the episode frame and yaw, pitch in degrees; ``keys`` are the
    episodes' opaque keys (``"k10-s3"``: context size 10, test scene 3), for logging only.
    """

    context_images: np.ndarray
    context_poses: np.ndarray
    target_images: np.ndarray
    keys: tuple[str, ...] = ()

    @property
    def size(self) -> int:
        return int(self.target_images.shape[0])

    @property
    def k(self) -> int:
        return int(self.context_images.shape[1])

    def context_poses7(self) -> np.ndarray:
        """Context poses as the models' 7-vector (x, y, z, sin yaw, cos yaw, sin pitch, cos pitch)."""
        return to_model_vector(self.context_poses.astype(np.float32))

    def subset(self, idx: list[int]) -> EpisodeBatch:
        return EpisodeBatch(read_only(self.context_images[idx]), read_only(self.context_poses[idx]),
                            read_only(self.target_images[idx]), tuple(self.keys[i] for i in idx))

    @classmethod
    def of(cls, context_images: np.ndarray, context_poses: np.ndarray, target_images: np.ndarray,
           keys: tuple[str, ...] | list[str] = ()) -> EpisodeBatch:
        """A batch over read-only copies of the arrays (what the harness hands a plugin)."""
        return cls(read_only(np.asarray(context_images, dtype=np.float32)), read_only(np.asarray(context_poses,
                   dtype=np.float64)), read_only(np.asarray(target_images, dtype=np.float32)), tuple(keys))


class EpisodeSource:
    """Loads episodes from a dataset's split (the test split for the benchmark), after checking its shards
    against the manifest (:func:`walker.checks.verify_split`)."""

    def __init__(self, root: Path | str, image_size: int = DEFAULT_IMAGE_SIZE, split: str = "test",
                 use_cache: bool = True):
        self.root = Path(root)
        self.data = WalkDataset(root)
        self.split = split
        self.image_size = int(image_size)
        self.frames = self.data.config.frames
        self.n_scenes = self.data.num_scenes(split)
        if self.n_scenes == 0:
            why = f"{root} has no {split} scenes"
            if split == "test":
                cfg = self.data.config
                why += (f": mcloc-gen holds out round(scenes x test fraction) = round({cfg.scenes} x "
                        f"{cfg.test_fraction:.3g}) scenes for testing; generate more scenes, or a larger --test-fraction")
            raise EpisodeError(why)
        if self.image_size < 1 or self.image_size > self.data.config.size:
            raise EpisodeError(f"image size must be in [1, {self.data.config.size}], got {image_size}")
        self.fingerprint = dataset_fingerprint(root)
        verify_split(self.data, split)
        self.use_cache = use_cache
        self._cache: np.ndarray | None = None
        self._raw = self.data.split_poses(split, raw=True).astype(np.float64)

    def specs(self, contexts: tuple[int, ...] = DEFAULT_CONTEXTS, seed: int = DEFAULT_SEED,
              episodes: int | None = None) -> list[EpisodeSpec]:
        return episode_specs(self.n_scenes, self.frames, contexts, seed, episodes)

    def _images(self, scenes: np.ndarray, frames: np.ndarray,
                out: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """float32 images (B, n - 1, 3, S, S) and (B, 3, S, S) of ``frames`` (B, n) of ``scenes`` (B,): all but
        the last frame of each row, and the last (written into ``out`` where given)."""
        ctx_out, tgt_out = out if out is not None else (None, None)
        size, full = self.image_size, self.data.config.size
        if self.use_cache and full % size == 0:
            if self._cache is None:
                self._cache = split_cache(self.data, self.fingerprint, self.split, size)
            sums = np.asarray(self._cache[scenes[:, None], frames])
            return to_float(sums[:, :-1], full // size, ctx_out), to_float(sums[:, -1], full // size, tgt_out)
        from walker.torch_data import downscale  # imports torch: only off the cached path (tests/test_startup.py)

        imgs = np.stack([downscale(self.data.scene(self.split, int(s), frames=f).images, size).numpy()
                         for s, f in zip(scenes, frames, strict=True)])
        if out is None:
            return np.ascontiguousarray(imgs[:, :-1]), np.ascontiguousarray(imgs[:, -1])
        ctx_out[:], tgt_out[:] = imgs[:, :-1], imgs[:, -1]
        return ctx_out, tgt_out

    @staticmethod
    def _index(specs: list[EpisodeSpec]) -> tuple[np.ndarray, np.ndarray]:
        scenes = np.array([s.scene for s in specs], dtype=np.int64)
        frames = np.array([[*s.context, s.target] for s in specs], dtype=np.int64)  # (B, k + 1); raises if k differ
        return scenes, frames

    def poses(self, specs: list[EpisodeSpec]) -> np.ndarray:
        """(B, k + 1, 5) poses of the episodes in their own frames: the k context poses, then the target's."""
        scenes, frames = self._index(specs)
        return episode_frame(self._raw[scenes[:, None], frames], frames.shape[1] - 1, POSITION_SCALE)

    def images(self, specs: list[EpisodeSpec]) -> tuple[np.ndarray, np.ndarray]:
        """Context (B, k, 3, S, S) and target (B, 3, S, S) float32 images."""
        return self._images(*self._index(specs))

    def batch_shapes(self, specs: list[EpisodeSpec]) -> list[tuple[np.dtype, tuple[int, ...]]]:
        """The dtypes and shapes of a batch's context images, context poses and target images."""
        b, k, s = len(specs), specs[0].k, self.image_size
        return [(np.dtype(np.float32), (b, k, 3, s, s)), (np.dtype(np.float64), (b, k, 5)),
                (np.dtype(np.float32), (b, 3, s, s))]

    def batch(self, specs: list[EpisodeSpec], out: list[np.ndarray] | None = None) -> EpisodeBatch:
        """What the plugin gets for ``specs`` (same k): read-only images, context poses and keys; with ``out``
        (arrays of :meth:`batch_shapes`), written into those and left writable, for the harness to copy."""
        arrays = out if out is not None else [np.empty(shape, dt) for dt, shape in self.batch_shapes(specs)]
        ctx, poses, tgt = arrays
        self._images(*self._index(specs), out=(ctx, tgt))
        poses[:] = self.poses(specs)[:, :-1]  # a copy: the slice's base holds the truth
        if out is None:  # fresh arrays, held by nobody else: read-only without a copy
            ctx, poses, tgt = (owned_read_only(a) for a in arrays)
        return EpisodeBatch(ctx, poses, tgt, tuple(s.key() for s in specs))

    def describe(self) -> dict[str, Any]:
        d = {"root": str(self.root.resolve()), "fingerprint": self.fingerprint, "split": self.split,
             "scenes": self.n_scenes, "frames_per_scene": self.frames, "image_size": self.image_size,
             "position_scale": POSITION_SCALE}
        content = self.data.manifest.get("content_fingerprint")
        if content is not None:  # datasets made before content digests have none: their runs compare by files
            d["content_fingerprint"] = content
        return d
