"""Pose labels: per-sequence centring with one global scale, the episode frame, and the models' 7-vector.

The single source of truth for how normalized poses are made from raw ones (docs/dataset.md):
``centre = mean of the sequence's raw eye positions over all its frames``;
``normalized xyz = (raw xyz - centre) / position_scale``; yaw and pitch stay in degrees.
Because the centre uses every frame, the target's own position takes part in it (see the docs).
"""

from __future__ import annotations

import numpy as np

EPISODE_POSITION_SCALE = 30.0
"""Blocks per unit of the episode frame (:func:`episode_frame`), shared by the benchmark and training: with
it the x, y grid [-1, 1]^2 holds 99.4-99.8% of targets (perf/frame_coverage.py, docs/benchmark.md)."""


def sequence_centre(raw: np.ndarray) -> np.ndarray:
    """Centre (3,) of a sequence's raw poses (frames, 5): the mean eye position."""
    return np.asarray(raw, dtype=np.float64)[:, :3].mean(axis=0)


def normalize(raw: np.ndarray, scale: float, centre: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normalized poses (float32, same shape) and the centre used."""
    raw = np.asarray(raw, dtype=np.float64)
    c = sequence_centre(raw) if centre is None else np.asarray(centre, dtype=np.float64)
    out = raw.copy()
    out[..., :3] = (raw[..., :3] - c) / scale
    return out.astype(np.float32), c


def denormalize(norm: np.ndarray, scale: float, centre: np.ndarray) -> np.ndarray:
    """Raw poses (float64) from normalized ones and the sequence's centre."""
    out = np.asarray(norm, dtype=np.float64).copy()
    out[..., :3] = out[..., :3] * scale + np.asarray(centre, dtype=np.float64)
    return out


def to_model_vector(poses: np.ndarray) -> np.ndarray:
    """(..., 5) poses (x, y, z, yaw deg, pitch deg) -> (..., 7) (x, y, z, sin yaw, cos yaw, sin pitch, cos pitch)."""
    p = np.asarray(poses)
    yaw, pitch = np.radians(p[..., 3]), np.radians(p[..., 4])
    return np.concatenate([p[..., :3], np.stack([np.sin(yaw), np.cos(yaw), np.sin(pitch), np.cos(pitch)], -1)],
                          axis=-1).astype(p.dtype if p.dtype.kind == "f" else np.float32)


def episode_frame(raw: np.ndarray, n_context: int, scale: float) -> np.ndarray:
    """Poses of episodes in their own frame (the benchmark's protocol v2 and its training examples).

    ``raw`` (..., n, 5) raw poses whose first ``n_context`` rows along the frame axis are the context:
    x, y, z become ``(raw - mean of the context's raw positions) / scale``; yaw and pitch are unchanged.
    Nothing but the context decides the frame, so it reveals nothing about the other rows."""
    raw = np.asarray(raw, dtype=np.float64)
    if not 1 <= n_context <= raw.shape[-2]:
        raise ValueError(f"n_context must be in [1, {raw.shape[-2]}], got {n_context}")
    out = raw.copy()
    out[..., :3] = (raw[..., :3] - raw[..., :n_context, :3].mean(axis=-2, keepdims=True)) / scale
    return out
