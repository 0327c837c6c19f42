"""Box downscaling of uint8 frames, exact: one implementation for training examples, the GQN export and the
benchmark, so models see the same pixels in training and in evaluation."""

from __future__ import annotations

import numpy as np


def block_sums(images: np.ndarray, size: int) -> np.ndarray:
    """uint8 (n, H, W, 3) -> uint16 (n, 3, size, size): sums over f x f blocks, f = H / size (exact)."""
    n, h = images.shape[0], images.shape[1]
    if h % size:
        raise ValueError(f"size {size} must divide the frame size {h}")
    f = h // size
    x = images.reshape(n, size, f, size, f, 3).sum(axis=(2, 4), dtype=np.uint16)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2))


def to_float(sums: np.ndarray, factor: int, out: np.ndarray | None = None) -> np.ndarray:
    """Block sums of ``factor`` x ``factor`` blocks -> float32 images in [0, 1] (the block means), into ``out``
    where given."""
    return np.multiply(sums, np.float32(1.0 / (factor * factor * 255.0)), dtype=np.float32, out=out)  # one pass


def to_uint8(sums: np.ndarray, factor: int) -> np.ndarray:
    """Block sums -> uint8 (n, size, size, 3) block means, rounded to the nearest level."""
    mean = np.round(sums.astype(np.float64) / (factor * factor))
    return np.ascontiguousarray(np.clip(mean, 0, 255).astype(np.uint8).transpose(0, 2, 3, 1))
