"""The benchmark's one-off cache of a split's downscaled frames, and the check of the split's shards.

Frames are stored as uint16 sums of each f x f pixel block (exact), in a NumPy file under
``$MCLOC_CACHE`` (default ``~/.cache/mcloc``), named by the dataset's fingerprint, split and size; it is
written to a temporary name and renamed when complete (a failed build removes it), and opened
memory-mapped. The benchmark computes its float images from these sums whether or not the cache is used,
so results do not depend on it.

Before a split is used, its shards are checked against the manifest's sha256 (:func:`verify_split`). The
check is remembered in a stamp beside the cache (each shard's size, modification time and checksum), so
it is hashed again only when a shard file changes.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from mcloc.downscale import block_sums, to_float
from mcloc.files import write_text_atomic
from walker.shards import ShardError, sha256

__all__ = ["block_sums", "cache_dir", "split_cache", "to_float", "verify_split"]


def cache_dir() -> Path:
    return Path(os.environ.get("MCLOC_CACHE", Path.home() / ".cache" / "mcloc"))


def verify_split(data: object, split: str, fingerprint: str) -> None:
    """Raise :class:`ShardError` naming the first shard of ``split`` that is missing or whose checksum differs
    from the manifest; shards unchanged since their last check (size and mtime) are not hashed again."""
    root = Path(data.root)  # type: ignore[attr-defined]
    man = data.manifest  # type: ignore[attr-defined]
    info = {s["file"]: s["sha256"] for s in man["shards"]}
    stamp_path = cache_dir() / f"verified-{fingerprint}-{split}.json"
    try:
        stamp = json.loads(stamp_path.read_text())
    except (OSError, ValueError):
        stamp = {}
    fresh = {}
    for name in man["splits"][split]["shards"]:
        path = root / name
        try:
            st = path.stat()
        except OSError as e:
            raise ShardError(f"shard {path} is missing ({e.strerror})") from e
        mark = [st.st_size, st.st_mtime_ns, info[name]]
        if stamp.get(name) != mark:
            if sha256(path) != info[name]:
                raise ShardError(f"shard {path} is corrupted: its sha256 differs from the manifest's "
                                 "(regenerate it, or fetch the dataset again)")
        fresh[name] = mark
    if fresh != stamp:
        stamp_path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(stamp_path, json.dumps(fresh))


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
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
        if arr.shape == shape and arr.dtype == np.uint16:
            return arr
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint16, shape=shape)
        for i in range(n):
            out[i] = block_sums(data.scene(split, i).images, size)  # type: ignore[attr-defined]
        out.flush()
        del out
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return np.load(path, mmap_mode="r", allow_pickle=False)
