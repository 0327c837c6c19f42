"""One dataset scene: a new world, a pruned blind walk, its rendered frames and labels.

Scene ``i`` of a dataset depends only on (master seed, i) and the config: attempt ``j`` of scene ``i``
draws its world seed and policy seed from ``SeedSequence(master, spawn_key=(i, j))``; rejected attempts
are followed by attempt j + 1. So any worker can make any scene, in any order.
"""

from __future__ import annotations

import resource
import time
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from PIL import Image

from mcloc.errors import McLocError
from worldgen import Renderer, World
from worldgen import blocks as B
from worldgen.pose import Pose, camera_rotation, pixel_rays

from .config import GenConfig, PruneConfig
from .labels import normalize
from .policy import Trajectory, walk

REJECT_REASONS = ("displacement", "open_water", "static_view")


class PruneError(McLocError):
    """Every attempt at a scene was pruned: the thresholds reject every walk (``scene``, ``rejected``)."""

    def __reduce__(self):  # noqa: ANN204 - survives the trip back from a worker process
        return (_prune_error, (str(self), self.fields))


def _prune_error(message: str, fields: dict) -> PruneError:
    return PruneError(message, **fields)


def attempt_seeds(master: int, index: int, attempt: int) -> tuple[int, int]:
    """(world seed, policy seed) of attempt ``attempt`` of scene ``index``."""
    s = np.random.SeedSequence(master, spawn_key=(index, attempt)).generate_state(2, dtype=np.uint64)
    return int(s[0] >> np.uint64(33)), int(s[1] >> np.uint64(1))


@dataclass
class SceneRecord:
    """A finished scene, ready to be written into a shard."""

    index: int
    attempt: int
    world_seed: int
    policy_seed: int
    biome: str
    lighting: str
    poses_raw: np.ndarray            # (frames, 5) float64
    poses: np.ndarray                # (frames, 5) float32, normalized
    centre: np.ndarray               # (3,) float64
    underwater: np.ndarray           # (frames,) bool
    frames: list[bytes]              # encoded frames (deflate streams, or raw bytes for "none")
    rejected: dict[str, int] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)


def displacement(traj: Trajectory) -> float:
    """Largest horizontal distance (blocks) of any frame from the first one."""
    d = traj.poses[:, :2] - traj.poses[0, :2]
    return float(np.sqrt((d * d).sum(1)).max())


def image_variation(images: np.ndarray) -> float:
    """Mean over pixels of the std across frames of 16x16 grey thumbnails (0-255): ~0 if all look alike."""
    thumbs = []
    for im in images:
        g = np.asarray(Image.fromarray(im).convert("L").resize((16, 16), Image.Resampling.BOX), dtype=np.float64)
        thumbs.append(g)
    return float(np.stack(thumbs).std(axis=0).mean())


def land_fraction(world: World, pose: Pose, depth: np.ndarray, fov: float, fog_end: float, step: int = 4) -> float:
    """Fraction of (every ``step``-th) pixels showing land: a surface hit that is not water, before the fog's end."""
    size = depth.shape[0]
    d = depth[::step, ::step].reshape(-1)
    rays = pixel_rays(size, fov)[::step, ::step].reshape(-1, 3)
    dist = d * np.linalg.norm(rays, axis=1)
    hit = (d > 0) & (dist < fog_end)
    if not hit.any():
        return 0.0
    rot = camera_rotation(pose.yaw, pose.pitch)
    dirs = rays[hit] @ rot.T
    pts = pose.position + dirs * d[hit, None] + 0.02 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    ids = world.blocks_at(pts[:, 0], pts[:, 1], pts[:, 2])
    land = (ids != B.AIR) & ~B.LIQUID[ids]
    return float(land.sum()) / d.size


def encode_frame(img: np.ndarray, compression: str, level: int) -> bytes:
    """A frame as its HDF5 chunk bytes: the deflate filter's zlib stream, or raw bytes."""
    raw = np.ascontiguousarray(img, dtype=np.uint8).tobytes()
    return zlib.compress(raw, level) if compression == "gzip" else raw


def decode_frame(data: bytes, compression: str, size: int) -> np.ndarray:
    raw = zlib.decompress(data) if compression == "gzip" else data
    return np.frombuffer(raw, dtype=np.uint8).reshape(size, size, 3)


def _prune(traj: Trajectory, prune: PruneConfig) -> str | None:
    if displacement(traj) < prune.min_displacement:
        return "displacement"
    return None


def make_scene(cfg: GenConfig, index: int, renderer: Renderer) -> SceneRecord:
    """Generate scene ``index`` of the dataset described by ``cfg`` (deterministic)."""
    t0 = time.perf_counter()
    rejected = dict.fromkeys(REJECT_REASONS, 0)
    n = cfg.policy.frames
    for attempt in range(cfg.prune.max_attempts):
        world_seed, policy_seed = attempt_seeds(cfg.seed, index, attempt)
        world = World(world_seed, cfg.world)
        traj = walk(world, np.random.default_rng(policy_seed), cfg.physics, cfg.policy)
        reason = _prune(traj, cfg.prune)
        if reason:
            rejected[reason] += 1
            continue
        probe = np.unique(np.linspace(0, n - 1, cfg.prune.probe_frames).round().astype(int))
        images: dict[int, np.ndarray] = {}
        land = []
        for i in probe:
            pose = Pose.from_array(traj.poses[i])
            images[int(i)], depth = renderer.render(world, pose, depth=True)
            fog_end = cfg.render.underwater_view if traj.underwater[i] else cfg.render.view_distance
            land.append(land_fraction(world, pose, depth, cfg.render.fov, fog_end))
        if float(np.mean(land)) < cfg.prune.min_land_fraction:
            rejected["open_water"] += 1
            continue
        if image_variation(np.stack(list(images.values()))) < cfg.prune.min_image_std:
            rejected["static_view"] += 1
            continue
        for i in range(n):
            if i not in images:
                images[i] = renderer.render(world, Pose.from_array(traj.poses[i]))
        frames = [encode_frame(images[i], cfg.compression, cfg.compression_level) for i in range(n)]
        poses, centre = normalize(traj.poses, cfg.position_scale)
        start = traj.poses[0]
        return SceneRecord(
            index=index, attempt=attempt, world_seed=world_seed, policy_seed=policy_seed,
            biome=world.biome_at(start[0], start[1]), lighting=world.lighting.name,
            poses_raw=traj.poses, poses=poses, centre=centre, underwater=traj.underwater, frames=frames,
            rejected=rejected,
            stats={"seconds": time.perf_counter() - t0, "stuck_events": traj.stuck_events, "jumps": traj.jumps,
                   "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0},
        )
    raise PruneError(f"scene {index}: all {cfg.prune.max_attempts} attempts were pruned ({rejected}); loosen the "
                     "prune thresholds (config keys prune.min_displacement, prune.min_land_fraction, "
                     "prune.min_image_std) or raise prune.max_attempts", scene=index, rejected=rejected)
