"""A one-off cache of a split's frames downscaled for the benchmark, so episodes load without decoding.

Frames are stored as uint16 sums of each f x f pixel block (exact), in a NumPy file under
``$MCLOC_CACHE`` (default ``~/.cache/mcloc``), named by the dataset's fingerprint, split and size; it is
written to a temporary name and renamed when complete, and opened memory-mapped. The benchmark computes its
float images from these sums whether or not the cache is used, so results do not depend on it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def cache_dir() -> Path:
    return Path(os.environ.get("MCLOC_CACHE", Path.home() / ".cache" / "mcloc"))


def block_sums(images: np.ndarray, size: int) -> np.ndarray:
    """uint8 (n, H, W, 3) -> uint16 (n, 3, size, size): sums over f x f blocks, f = H / size."""
    n, h = images.shape[0], images.shape[1]
    f = h // size
    x = images.reshape(n, size, f, size, f, 3).sum(axis=(2, 4), dtype=np.uint16)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2))


def to_float(sums: np.ndarray, factor: int) -> np.ndarray:
    """Block sums -> float32 images in [0, 1] (the block means)."""
    return sums.astype(np.float32) * np.float32(1.0 / (factor * factor * 255.0))


def split_cache(data: object, fingerprint: str, split: str, size: int) -> np.ndarray | None:
    """The memory-mapped (scenes, frames, 3, size, size) block sums of ``split``, building them if needed;
    None when the image size is not a divisor of the frame size (then the caller decodes frames)."""
    cfg = data.config  # type: ignore[attr-defined]
    if cfg.size % size:
        return None
    path = cache_dir() / f"{fingerprint}-{split}-{size}.npy"
    n = data.num_scenes(split)  # type: ignore[attr-defined]
    shape = (n, cfg.frames, 3, size, size)
    if path.exists():
        arr = np.load(path, mmap_mode="r")
        if arr.shape == shape and arr.dtype == np.uint16:
            return arr
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint16, shape=shape)
    for i in range(n):
        out[i] = block_sums(data.scene(split, i).images, size)  # type: ignore[attr-defined]
    out.flush()
    del out
    os.replace(tmp, path)
    return np.load(path, mmap_mode="r")
