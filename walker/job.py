"""The job folder of a generation run (``OUT/.work``): its lock, its config record, where in-progress scenes
wait, and the checks that an output folder can be used as asked."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

from mcloc.errors import McLocError
from mcloc.files import folder_lock, make_folder

from .config import GenConfig, recorded
from .scene_file import SUFFIX as SCENE_SUFFIX
from .shards import FORMAT

WORK = ".work"


class GenError(McLocError):
    """Bad input or an output folder that cannot be used as asked (the CLI exits with code 2)."""


# The smallest share of the raw frame bytes a shard takes on disk (gzip of rendered worlds; the paper's data:
# about 20%): an estimate below it would refuse datasets that fit.
MIN_DISK_SHARE = 0.05


def check_fits(cfg: GenConfig, out: Path, workers: int) -> None:
    """Refuse, before any work, a dataset whose frames cannot fit the disk under ``out`` or whose per-scene
    buffers (one sequence of frames per worker, twice) cannot fit the memory available now."""
    import shutil

    import psutil

    frame = cfg.size * cfg.size * 3
    per_scene = cfg.frames * frame
    need_mem = 2 * per_scene * workers
    avail = psutil.virtual_memory().available
    if need_mem > avail:
        raise GenError(f"{cfg.frames} frames of {cfg.size} x {cfg.size} need about {need_mem / 2**30:.1f} GiB of "
                       f"memory for {workers} worker(s) (one sequence each, twice); {avail / 2**30:.1f} GiB is "
                       "available: use fewer --frames, a smaller --size or fewer --workers")
    disk = cfg.scenes * per_scene * MIN_DISK_SHARE
    probe = out
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    usage = shutil.disk_usage(probe)
    free = usage.free
    if usage.total and disk > free:  # a pseudo file system (/proc) reports no size: creating the folder will fail
        raise GenError(f"{cfg.scenes} scenes of {cfg.frames} frames at {cfg.size} x {cfg.size} need at least "
                       f"{disk / 2**30:.1f} GiB on disk (at {MIN_DISK_SHARE:.0%} of the raw frames after "
                       f"compression); {free / 2**30:.1f} GiB is free under {probe}")


def check_out(out: Path) -> None:
    make_folder(out, GenError)


def config_record(cfg: GenConfig, hide_seed: bool = False) -> dict[str, Any]:
    return {"config": recorded(cfg, hide_seed), "format": FORMAT}


def same_config(a: dict[str, Any], cfg: GenConfig, hide_seed: bool = False) -> bool:
    return json.loads(json.dumps(a)) == json.loads(json.dumps(recorded(cfg, hide_seed)))


def config_diff(a: dict[str, Any], cfg: GenConfig, hide_seed: bool = False) -> str:
    b = json.loads(json.dumps(recorded(cfg, hide_seed)))
    diffs = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            diffs.append(f"{k}: folder has {a.get(k)!r}, asked {b.get(k)!r}")
    return "; ".join(diffs[:5])


def lock(work: Path) -> contextlib.AbstractContextManager[None]:
    """The generation's lock on its work folder (one mcloc-gen per --out)."""
    return folder_lock(work, "mcloc-gen", "lock", shown=work.parent)


def scene_path(work: Path, i: int) -> Path:
    """Where scene ``i`` waits for its shard."""
    return work / "scenes" / f"{i:08d}{SCENE_SUFFIX}"
