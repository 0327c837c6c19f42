"""In-progress scenes on disk (``OUT/.work/scenes/*.npz``), in a format that cannot carry code.

A finished scene waits in the work folder until its shard is written. It is stored as an uncompressed
``.npz``: arrays, the encoded frames concatenated with their offsets, and the two dicts as JSON text. It is
read with ``allow_pickle=False``, so a work folder someone hands over cannot run code when the run is
resumed. Files of any other kind in the folder (for example a ``.pkl`` of older versions) are never opened.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mcloc.files import atomic_open

from .scene import SceneRecord

SUFFIX = ".npz"


def save_scene(path: Path, rec: SceneRecord) -> None:
    """Write ``rec`` atomically to ``path``."""
    sizes = np.array([len(f) for f in rec.frames], dtype=np.int64)
    blob = np.frombuffer(b"".join(rec.frames), dtype=np.uint8)
    meta = {"index": rec.index, "attempt": rec.attempt, "world_seed": rec.world_seed, "policy_seed": rec.policy_seed,
            "biome": rec.biome, "lighting": rec.lighting, "rejected": rec.rejected, "stats": rec.stats}
    with atomic_open(path, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), poses_raw=rec.poses_raw, poses=rec.poses, centre=rec.centre,
                 underwater=rec.underwater, frame_sizes=sizes, frames=blob)


def load_scene(path: Path, index: int) -> SceneRecord | None:
    """The scene stored at ``path`` if it is scene ``index`` and reads cleanly, else None (it is made again)."""
    if path.suffix != SUFFIX:
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            ends = np.cumsum(z["frame_sizes"])
            blob = z["frames"].tobytes()
            frames = [blob[e - n:e] for e, n in zip(ends.tolist(), z["frame_sizes"].tolist(), strict=True)]
            rec = SceneRecord(index=int(meta["index"]), attempt=int(meta["attempt"]),
                              world_seed=int(meta["world_seed"]), policy_seed=int(meta["policy_seed"]),
                              biome=str(meta["biome"]), lighting=str(meta["lighting"]), poses_raw=z["poses_raw"],
                              poses=z["poses"], centre=z["centre"], underwater=z["underwater"], frames=frames,
                              rejected=dict(meta["rejected"]), stats=dict(meta["stats"]))
    except Exception:  # noqa: BLE001 - a file we cannot read is simply made again
        return None
    return rec if rec.index == index else None
