"""Reading a generated dataset: scenes by split and index, their frames, poses and metadata."""

from __future__ import annotations

import json
import os
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from worldgen import World

from .config import from_record
from .scene import decode_frame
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
        self.config = from_record(self.manifest["config"])
        self._shards = {s["file"]: s for s in self.manifest["shards"]}
        self._files: dict[str, h5py.File] = {}
        self._small: dict[str, dict[str, Any]] = {}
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
            self._files, self._small, self._pid = {}, {}, os.getpid()
        f = self._files.get(name)
        if f is None:
            f = self._files[name] = open_shard(self.root / name)
        return f

    def _arrays(self, name: str) -> dict[str, Any]:
        """The shard's small per-scene arrays, read once (a few kB per scene)."""
        small = self._small.get(name)
        if small is None:
            h = self._file(name)
            small = {k: h[k][()] for k in ("poses", "poses_raw", "centre", "scene_index", "attempt", "world_seed",
                                           "policy_seed", "biome", "lighting")}
            self._small[name] = small
        return small

    def scene_fields(self, split: str, i: int) -> dict[str, np.ndarray]:
        """Every per-scene array of scene ``i`` of ``split`` but its images (poses, labels, seeds, rejection
        counts...), by the shard's dataset names, as stored."""
        name, j = self._locate(split, i)
        h = self._file(name)
        return {k: h[k][j] for k in sorted(h) if k != "images"}

    def _frame(self, h: h5py.File, j: int, f: int) -> np.ndarray:
        ds = h["images"]
        try:
            if ds.compression == "gzip":  # decompress the frame's chunk directly: much faster than a selection
                return decode_frame(ds.id.read_direct_chunk((j, f, 0, 0, 0))[1], "gzip", ds.shape[2])
            return ds[j, f]
        except (zlib.error, OSError, ValueError) as e:
            raise ShardError(f"{h.filename}: frame {f} of scene {j} cannot be decoded ({e}); the shard is corrupted: "
                             "check it with mcloc-gen verify and regenerate it") from None

    def scene(self, split: str, i: int, frames: list[int] | np.ndarray | None = None) -> Scene:
        """Scene ``i`` of ``split`` (0-based within the split); optionally only some frames, in the order given."""
        name, j = self._locate(split, i)
        h = self._file(name)
        a = self._arrays(name)
        n = a["poses"].shape[1]
        sel = np.arange(n) if frames is None else np.asarray(frames, dtype=np.int64)
        if sel.size and (sel.min() < 0 or sel.max() >= n):
            raise IndexError(f"frames must be in [0, {n}), got {frames}")
        images = np.stack([self._frame(h, j, int(f)) for f in sel]) if sel.size else np.zeros((0,), np.uint8)
        meta = {k: (a[k][j].decode() if isinstance(a[k][j], bytes) else a[k][j].item())
                for k in ("scene_index", "attempt", "world_seed", "policy_seed", "biome", "lighting")}
        return Scene(split=split, index=int(meta["scene_index"]), images=images, poses=a["poses"][j][sel],
                     poses_raw=a["poses_raw"][j][sel], centre=a["centre"][j], meta=meta)

    def poses(self, split: str, i: int, raw: bool = False) -> np.ndarray:
        """All frames' poses (frames, 5) of scene ``i`` of ``split``, normalized (default) or raw; no images read."""
        name, j = self._locate(split, i)
        return self._arrays(name)["poses_raw" if raw else "poses"][j]

    def split_poses(self, split: str, raw: bool = False) -> np.ndarray:
        """The poses (scenes, frames, 5) of every scene of ``split``, in order; no images read."""
        names = self.manifest["splits"][split]["shards"]
        key = "poses_raw" if raw else "poses"
        if not names:
            return np.zeros((0, self.config.frames, 5), np.float64 if raw else np.float32)
        # one dataset per shard, not all of its small arrays
        return np.concatenate([self._small[n][key] if n in self._small else self._file(n)[key][()] for n in names])

    def world(self, split: str, i: int) -> Any:
        """The scene's world, regenerated from its metadata (to re-render or check a frame)."""
        name, j = self._locate(split, i)
        return World(int(self._arrays(name)["world_seed"][j]), self.config.world)

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files = {}

    def __getstate__(self) -> dict[str, Any]:
        d = self.__dict__.copy()
        d["_files"], d["_small"] = {}, {}
        return d

    def summary(self) -> dict[str, Any]:
        m = self.manifest
        return {"scenes": self.config.scenes, "frames": self.config.scenes * self.config.frames,
                "splits": {k: v["scenes"] for k, v in m["splits"].items()}, "bytes": m["bytes"],
                "rejected": m["rejected"], "config": json.loads(json.dumps(m["config"]))}
