"""Reading a generated dataset: scenes by split and index, their frames, poses and metadata."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .config import GenConfig
from .shards import ShardError, load_manifest, open_shard, sha256


@dataclass
class Scene:
    """One scene (sequence) read from a shard."""

    split: str
    index: int                # scene index in the dataset (what its seeds derive from)
    images: np.ndarray        # (frames, size, size, 3) uint8
    poses: np.ndarray         # (frames, 5) float32 normalized
    poses_raw: np.ndarray     # (frames, 5) float64
    centre: np.ndarray        # (3,) float64
    meta: dict[str, Any]


class WalkDataset:
    """A dataset folder written by ``mcloc-gen``. Shards are opened lazily, once per process."""

    def __init__(self, root: Path | str, verify: bool = False):
        self.root = Path(root)
        self.manifest = load_manifest(self.root)
        self.config = GenConfig.from_dict(self.manifest["config"])
        self._shards = {s["file"]: s for s in self.manifest["shards"]}
        self._files: dict[str, h5py.File] = {}
        self._pid = os.getpid()
        if verify:
            self.verify()

    def verify(self) -> None:
        """Check every shard's checksum against the manifest (raises :class:`ShardError`)."""
        for name, info in self._shards.items():
            path = self.root / name
            if not path.exists():
                raise ShardError(f"{path} is missing")
            if sha256(path) != info["sha256"]:
                raise ShardError(f"{path} is corrupted (checksum differs from the manifest)")

    @property
    def position_scale(self) -> float:
        return self.config.position_scale

    def __len__(self) -> int:
        return self.config.scenes

    def num_scenes(self, split: str) -> int:
        return int(self.manifest["splits"][split]["scenes"])

    def _locate(self, split: str, i: int) -> tuple[str, int]:
        if not 0 <= i < self.num_scenes(split):
            raise IndexError(f"{split} has {self.num_scenes(split)} scenes, asked for {i}")
        start = 0 if split == "train" else self.config.n_train
        idx = start + i
        for name in self.manifest["splits"][split]["shards"]:
            a, b = self._shards[name]["scenes"]
            if a <= idx < b:
                return name, idx - a
        raise IndexError(i)

    def _file(self, name: str) -> h5py.File:
        if os.getpid() != self._pid:  # a forked DataLoader worker must not share HDF5 handles
            self._files, self._pid = {}, os.getpid()
        f = self._files.get(name)
        if f is None:
            f = self._files[name] = open_shard(self.root / name)
        return f

    def scene(self, split: str, i: int, frames: list[int] | np.ndarray | None = None) -> Scene:
        """Scene ``i`` of ``split`` (0-based within the split); optionally only some frames (sorted order kept)."""
        name, j = self._locate(split, i)
        h = self._file(name)
        if frames is None:
            images = h["images"][j]
            sel = slice(None)
        else:
            sel = np.asarray(frames, dtype=np.int64)
            order = np.argsort(sel)
            uniq, inv = np.unique(sel[order], return_inverse=True)
            got = h["images"][j, uniq]
            images = np.empty((len(sel), *got.shape[1:]), dtype=np.uint8)
            images[order] = got[inv]
        meta = {k: (h[k][j].decode() if isinstance(h[k][j], bytes) else h[k][j].item())
                for k in ("scene_index", "attempt", "world_seed", "policy_seed", "biome", "lighting")}
        return Scene(split=split, index=int(meta["scene_index"]), images=images, poses=h["poses"][j][sel],
                     poses_raw=h["poses_raw"][j][sel], centre=h["centre"][j], meta=meta)

    def world(self, split: str, i: int) -> Any:
        """The scene's world, regenerated from its metadata (to re-render or check a frame)."""
        from worldgen import World

        name, j = self._locate(split, i)
        return World(int(self._file(name)["world_seed"][j]), self.config.world)

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files = {}

    def __getstate__(self) -> dict[str, Any]:
        d = self.__dict__.copy()
        d["_files"] = {}
        return d

    def summary(self) -> dict[str, Any]:
        m = self.manifest
        return {"scenes": self.config.scenes, "frames": self.config.scenes * self.config.frames,
                "splits": {k: v["scenes"] for k, v in m["splits"].items()}, "bytes": m["bytes"],
                "rejected": m["rejected"], "config": json.loads(json.dumps(m["config"]))}
