"""The dataset on disk: HDF5 shards of scenes, their checksums, and the manifest (docs/dataset.md).

A shard holds consecutive scenes of one split. Frames are stored one HDF5 chunk per frame; the worker
that rendered a frame already compressed it with the deflate filter's exact byte format, so the writer
only copies chunks (``write_direct_chunk``) and the files stay readable by any HDF5 reader.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mcloc.errors import McLocError
from mcloc.files import atomic_open
from worldgen.pose import camera_record

from .config import GenConfig
from .scene import REJECT_REASONS, SceneRecord

FORMAT = "mcloc-walk"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"


def generator_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mcloc")
    except PackageNotFoundError:  # running from a source tree
        return "0+unknown"


def shard_name(split: str, k: int) -> str:
    return f"{split}-{k:05d}.h5"


def sha256(path: Path, block: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def write_json_atomic(path: Path, data: Any) -> None:
    with atomic_open(path) as f:
        json.dump(data, f, indent=1, sort_keys=True)


def write_shard(path: Path, records: list[SceneRecord], cfg_dict: dict[str, Any], split: str, shard: int) -> None:
    """Write ``records`` (in scene order) to ``path``; the caller renames it into place when complete."""
    size = int(cfg_dict["size"])
    n, f = len(records), len(records[0].frames)
    gz = cfg_dict["compression"] == "gzip"
    str_t = h5py.string_dtype("utf-8")
    with h5py.File(path, "w", libver=("v110", "v110")) as h:
        h.attrs["format"] = FORMAT
        h.attrs["format_version"] = FORMAT_VERSION
        h.attrs["generator_version"] = generator_version()
        h.attrs["config"] = json.dumps(cfg_dict, sort_keys=True)
        h.attrs["split"] = split
        h.attrs["shard"] = shard
        h.attrs["position_scale"] = float(cfg_dict["position_scale"])
        h.attrs["scene_start"] = records[0].index
        h.attrs["scene_stop"] = records[-1].index + 1
        h.attrs["camera"] = json.dumps(camera_record(size, float(cfg_dict["render"]["fov"])), sort_keys=True)
        kw: dict[str, Any] = {"compression": "gzip", "compression_opts": int(cfg_dict["compression_level"])} if gz else {}
        img = h.create_dataset("images", shape=(n, f, size, size, 3), dtype=np.uint8, chunks=(1, 1, size, size, 3), **kw)
        for i, r in enumerate(records):
            for j, data in enumerate(r.frames):
                img.id.write_direct_chunk((i, j, 0, 0, 0), data)
        h.create_dataset("poses", data=np.stack([r.poses for r in records]).astype(np.float32))
        h.create_dataset("poses_raw", data=np.stack([r.poses_raw for r in records]).astype(np.float64))
        h.create_dataset("underwater", data=np.stack([r.underwater for r in records]).astype(bool))
        h.create_dataset("centre", data=np.stack([r.centre for r in records]).astype(np.float64))
        for key in ("index", "attempt", "world_seed", "policy_seed"):
            h.create_dataset("scene_index" if key == "index" else key,
                             data=np.array([getattr(r, key) for r in records], dtype=np.int64))
        h.create_dataset("biome", data=[r.biome for r in records], dtype=str_t)
        h.create_dataset("lighting", data=[r.lighting for r in records], dtype=str_t)
        for reason in records[0].rejected:
            h.create_dataset(f"rejected_{reason}", data=np.array([r.rejected[reason] for r in records], dtype=np.int32))
        for name, desc in (("images", "uint8 RGB frames (scene, frame, row, col, channel); row 0 is the top"),
                           ("poses", "normalized poses x, y, z (centred per scene, / position_scale), yaw, pitch (deg)"),
                           ("poses_raw", "eye poses x, y, z in blocks, yaw, pitch in degrees"),
                           ("centre", "per-scene centre subtracted from raw xyz before scaling")):
            h[name].attrs["description"] = desc


class ShardError(McLocError):
    """A shard is missing, unreadable or does not match its recorded checksum."""


def open_shard(path: Path) -> h5py.File:
    """Open a shard read-only, checking its format marker and version."""
    try:
        h = h5py.File(path, "r")
    except OSError as e:
        raise ShardError(f"{path}: not a readable HDF5 file ({e})") from e
    if h.attrs.get("format") != FORMAT:
        h.close()
        raise ShardError(f"{path}: not an mcloc walk shard")
    if int(h.attrs.get("format_version", -1)) != FORMAT_VERSION:
        v = h.attrs.get("format_version")
        h.close()
        raise ShardError(f"{path}: format version {v}, this mcloc reads {FORMAT_VERSION}")
    return h


def load_manifest(root: Path) -> dict[str, Any]:
    p = Path(root) / MANIFEST
    if not p.exists():
        raise ShardError(f"{root}: no {MANIFEST}; is this a complete mcloc-gen dataset?")
    try:
        with open(p) as f:
            man = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ShardError(f"{p} cannot be read ({e}); it is truncated or not a manifest: regenerate the dataset "
                         "(re-run the same mcloc-gen command) or fetch it again") from None
    if not isinstance(man, dict) or not isinstance(man.get("shards"), list) or not isinstance(man.get("splits"), dict):
        raise ShardError(f"{p} is not an mcloc-gen manifest (no shards or splits)")
    check_shard_names(man, p)
    return man


def check_shard_names(man: dict[str, Any], where: Path) -> None:
    """Every shard is a plain file name inside the dataset folder (no folder part: an absolute path, ``..`` or
    ``/dev/zero`` is refused), listed once, and every split names only listed shards."""
    names = []
    for s in man["shards"]:
        name = s.get("file") if isinstance(s, dict) else None
        if not isinstance(name, str) or not name or name in (".", "..") or Path(name).name != name or "\\" in name:
            raise ShardError(f"{where}: shard file {name!r} is not a plain file name inside the dataset folder")
        if not isinstance(s.get("sha256"), str) or not isinstance(s.get("scenes"), list):
            raise ShardError(f"{where}: shard {name!r} has no sha256 or scenes entry")
        names.append(name)
    if len(set(names)) != len(names):
        raise ShardError(f"{where}: a shard is listed twice")
    for split, info in man["splits"].items():
        shards = info.get("shards") if isinstance(info, dict) else None
        if not isinstance(shards, list):
            raise ShardError(f"{where}: split {split!r} lists no shards")
        missing = [x for x in shards if x not in names]
        if missing:
            raise ShardError(f"{where}: split {split!r} names shard {missing[0]!r}, which the shards list lacks")


@dataclass(frozen=True)
class ShardPlan:
    split: str
    k: int
    scenes: range

    @property
    def name(self) -> str:
        return shard_name(self.split, self.k)


def plan_shards(cfg: GenConfig) -> list[ShardPlan]:
    """Train shards cover scenes [0, n_train), test shards [n_train, scenes), ``shard_size`` scenes each."""
    plans = []
    for split, lo, hi in (("train", 0, cfg.n_train), ("test", cfg.n_train, cfg.scenes)):
        for k, s in enumerate(range(lo, hi, cfg.shard_size)):
            plans.append(ShardPlan(split, k, range(s, min(s + cfg.shard_size, hi))))
    return plans


def tally(items: Any) -> dict[str, int]:
    """Counts of each distinct item, sorted by item (the manifest's biome and lighting counts)."""
    return dict(sorted(Counter(items).items()))


def content_fingerprint(config: dict[str, Any], shard_digests: list[str]) -> str:
    """A short hash of the recorded config and the shards' content digests
    (:func:`walker.content.shard_content`), in the manifest's shard order."""
    h = hashlib.sha256(json.dumps(config, sort_keys=True, separators=(",", ":")).encode())
    for d in shard_digests:
        h.update(d.encode())
    return h.hexdigest()[:16]


def write_manifest(cfg: GenConfig, out: Path, plans: list[ShardPlan], work: Path,
                   config: dict[str, Any] | None = None, made_by: dict[str, Any] | None = None) -> None:
    """The manifest of a finished dataset; ``config``: the config as recorded (default ``cfg.to_dict()``);
    ``made_by``: what made it (:func:`walker.content.made_by`); the content fingerprint when every shard has its
    content digest."""
    old: dict[str, Any] = {}
    if (out / MANIFEST).exists():
        with open(out / MANIFEST) as f:
            old = {s["file"]: s for s in json.load(f)["shards"]}
    shards = []
    for p in plans:
        side = work / "shards" / (p.name + ".json")
        if side.exists():
            with open(side) as f:
                shards.append(json.load(f))
        else:
            shards.append(old[p.name])
    splits = {}
    for split in ("train", "test"):
        ss = [s for s in shards if s["split"] == split]
        splits[split] = {"scenes": sum(s["scenes"][1] - s["scenes"][0] for s in ss), "shards": [s["file"] for s in ss]}
    rejected = {k: sum(s["rejected"][k] for s in shards) for k in REJECT_REASONS}
    man = {"format": FORMAT, "format_version": FORMAT_VERSION, "generator_version": generator_version(),
           "config": cfg.to_dict() if config is None else config, "frames_per_scene": cfg.frames, "splits": splits,
           "shards": shards,
           "rejected": rejected, "bytes": sum(s["bytes"] for s in shards),
           "camera": camera_record(cfg.size, cfg.render.fov)}
    if all("content" in s for s in shards):
        man["content_fingerprint"] = content_fingerprint(man["config"], [s["content"]["sha256"] for s in shards])
    if made_by is not None:
        man["made_by"] = made_by
    write_json_atomic(out / MANIFEST, man)
