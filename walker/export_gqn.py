"""Export to the layout that PyTorch GQN code bases read (after converting DeepMind's gqn-datasets).

For each split, files ``OUT/<split>/<n>.pt.gz``: gzip-compressed ``torch.save`` of a list of up to ``batch``
scenes, each a tuple ``(frames, cameras)`` of tensors only, so that readers load them with
``torch.load(weights_only=True)`` (PyTorch's default since 2.6): frames uint8 (100, S, S, 3) and cameras
float32 (100, 5) as
(x, y, z, yaw, pitch) with the angles in radians, as gqn-datasets stores its cameras. Positions are the
normalized ones by default (docs/dataset.md), or the raw block coordinates with ``raw=True``.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import torch

from mcloc.downscale import block_sums, to_uint8
from mcloc.errors import McLocError
from mcloc.files import atomic_open

from .reader import WalkDataset


def _resize(images: np.ndarray, size: int) -> np.ndarray:
    h = images.shape[1]
    if h % size:
        raise McLocError(f"--size must divide the frame size {h}, got {size}")
    return images if h == size else to_uint8(block_sums(images, size), h // size)


def export_gqn(data: Path | str, out: Path | str, size: int = 64, batch: int = 32, raw: bool = False,
               splits: tuple[str, ...] = ("train", "test")) -> list[Path]:
    """Write the export; returns the files written."""
    ds = WalkDataset(data)
    written = []
    for split in splits:
        folder = Path(out) / split
        folder.mkdir(parents=True, exist_ok=True)
        n = ds.num_scenes(split)
        for fi, start in enumerate(range(0, n, batch)):
            items = []
            for i in range(start, min(start + batch, n)):
                sc = ds.scene(split, i)
                p = (sc.poses_raw if raw else sc.poses).astype(np.float64)
                cams = np.column_stack([p[:, :3], np.radians(p[:, 3]), np.radians(p[:, 4])]).astype(np.float32)
                items.append((torch.from_numpy(np.ascontiguousarray(_resize(sc.images, size))), torch.from_numpy(cams)))
            path = folder / f"{fi}.pt.gz"
            with atomic_open(path, "wb") as out_file, gzip.GzipFile(fileobj=out_file, mode="wb") as f:
                torch.save(items, f)
            written.append(path)
    return written
