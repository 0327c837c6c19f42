"""The dataset's read side, one home for everyone who reads a dataset (the walker's tools, the benchmark and
training): its fingerprint, the check of a split's shards against the manifest, and the one-off cache of a
split's downscaled frames, with its own checksum.

What a run trusts (docs/benchmark.md): every shard of the split it reads is hashed (sha256) when the split is
opened, every time; the cache file is hashed when it is opened, against the checksum written beside it when it
was built. Both cost one sequential read of the files (about 1 s per GiB on this project's machine), small beside
scoring or training on them.

Frames are cached as uint16 sums of each f x f pixel block (exact), in a NumPy file under ``$MCLOC_CACHE``
(default ``~/.cache/mcloc``) named by the dataset's fingerprint, split and size; it is written to a temporary
name and renamed when complete (a failed build removes it), and opened memory-mapped. Float images are computed
from these sums whether or not the cache is used, so results do not depend on it.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np

from mcloc.downscale import block_sums
from mcloc.files import file_lock, temp_beside, write_text_atomic

from .shards import ShardError, load_manifest, sha256

__all__ = ["cache_dir", "dataset_fingerprint", "split_cache", "verify_split"]


def cache_dir() -> Path:
    return Path(os.environ.get("MCLOC_CACHE", Path.home() / ".cache" / "mcloc"))


def dataset_fingerprint(root: Path | str) -> str:
    """A short hash of the dataset's manifest checksums: results and checkpoints name the exact data they used."""
    man = load_manifest(Path(root))
    return hashlib.sha256("".join(s["sha256"] for s in man["shards"]).encode()).hexdigest()[:16]


def verify_split(data: Any, split: str) -> None:
    """Hash every shard of ``split`` and raise :class:`ShardError` naming the first that is missing, not a regular
    file, or whose sha256 differs from the manifest's."""
    root = Path(data.root)
    man = data.manifest
    if split not in man["splits"]:
        raise ShardError(f"{root}: the manifest has no {split!r} split")
    info = {s["file"]: s["sha256"] for s in man["shards"]}
    for name in man["splits"][split]["shards"]:
        path = root / name
        if not path.is_file():
            why = "is missing" if not path.exists() else "is not a regular file"
            raise ShardError(f"shard {path} {why}")
        if sha256(path) != info[name]:
            raise ShardError(f"shard {path} is corrupted: its sha256 differs from the manifest's "
                             "(regenerate it, or fetch the dataset again)")


def _sum_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def split_cache(data: Any, fingerprint: str, split: str, size: int) -> np.ndarray | None:
    """The memory-mapped (scenes, frames, 3, size, size) block sums of ``split``, building them if needed (or
    again, if the file no longer matches the checksum written when it was built); None when ``size`` does not
    divide the frame size (then the caller decodes frames)."""
    cfg = data.config
    if cfg.size % size:
        return None
    path = cache_dir() / f"{fingerprint}-{split}-{size}.npy"
    shape = (data.num_scenes(split), cfg.frames, 3, size, size)
    arr = _valid(path, shape)
    if arr is None:
        # one builder at a time (the Dask workers of a run, two users' runs): the others wait and take its file
        with file_lock(path.with_name(path.name + ".lock")):
            arr = _valid(path, shape)
            if arr is None:
                _build(data, split, size, shape, path)
                arr = np.load(path, mmap_mode="r", allow_pickle=False)
    return arr


def _valid(path: Path, shape: tuple[int, ...]) -> np.ndarray | None:
    """The cache at ``path``, memory-mapped, if it is there whole: its checksum and its shape match."""
    if not path.exists():
        return None
    try:
        ok = _sum_path(path).read_text().strip() == sha256(path)
    except OSError:
        ok = False
    if not ok:
        return None
    arr = np.load(path, mmap_mode="r", allow_pickle=False)
    return arr if arr.shape == shape and arr.dtype == np.uint16 else None


def _build(data: Any, split: str, size: int, shape: tuple[int, ...], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_beside(path)  # an array written in place (a memmap), so not through atomic_open
    try:
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint16, shape=shape)
        for i in range(shape[0]):
            out[i] = block_sums(data.scene(split, i).images, size)
        out.flush()
        del out
        write_text_atomic(_sum_path(path), sha256(tmp) + "\n")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
