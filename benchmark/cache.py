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

from walker.downscale import block_sums, to_float

__all__ = ["block_sums", "cache_dir", "split_cache", "to_float"]


def cache_dir() -> Path:
    return Path(os.environ.get("MCLOC_CACHE", Path.home() / ".cache" / "mcloc"))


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
