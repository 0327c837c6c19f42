"""``generate(cfg, out)``: make (or finish) a dataset, locally or on a Dask cluster. The CLI wraps this.

Crash safety: every scene a worker finishes is saved under ``out/.work/scenes`` (temporary name, then
rename); when all scenes of a shard are there, the shard is written as ``NAME.h5.tmp``, its checksum is
recorded in ``.work/shards/NAME.json``, and only then is it renamed to ``NAME.h5``. A run killed at any
point therefore loses at most the scenes in flight, and a re-run with the same arguments picks up the rest.
The manifest is written last, and ``.work`` is removed.

The parts live in their own modules: :mod:`walker.job` (the work folder, its lock and config record),
:mod:`walker.backends` (local processes or Dask), :mod:`walker.shards` (shard plan, shards, manifest) and
:mod:`walker.scene_file` (in-progress scenes); this module is the orchestration.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcloc.dask_client import BACKENDS

from .backends import run_dask, run_local, scene_task
from .config import GenConfig
from .config import recorded as recorded_config
from .content import made_by, shard_content
from .job import GenError, check_fits, check_out, config_diff, config_record, lock, same_config, scene_path
from .scene import REJECT_REASONS
from .scene_file import load_scene, save_scene
from .shards import (
    MANIFEST,
    ShardError,
    ShardPlan,
    load_manifest,
    plan_shards,
    sha256,
    tally,
    write_json_atomic,
    write_manifest,
    write_shard,
)

log = logging.getLogger("mcloc.gen")


@dataclass
class Summary:
    scenes: int = 0
    scenes_generated: int = 0
    frames_generated: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    bytes: int = 0
    nothing_to_do: bool = False
    peak_worker_rss_mb: float = 0.0

    @property
    def frames_per_s(self) -> float:
        return self.frames_generated / self.seconds if self.seconds > 0 else 0.0

    def text(self) -> str:
        if self.nothing_to_do:
            return f"dataset complete: {self.scenes} scenes, {self.bytes / 2**20:.1f} MiB; nothing to do"
        acc = self.scenes_generated
        rej = sum(self.rejected.values())
        rate = rej / (rej + acc) if rej + acc else 0.0
        return (f"scenes {self.scenes} ({acc} generated now), frames {self.frames_generated}, "
                f"rejected {rej} walks ({rate:.1%}: " + ", ".join(f"{k} {v}" for k, v in self.rejected.items())
                + f"), time {self.seconds:.1f} s, {self.frames_per_s:.1f} frames/s, "
                f"{self.bytes / 2**20:.1f} MiB on disk, peak worker RSS {self.peak_worker_rss_mb:.0f} MiB")


def generate(cfg: GenConfig, out: Path | str, workers: int | None = None, backend: str = "local",
             scheduler: str | None = None, progress: Callable[[int, int], None] | None = None,
             hide_seed: bool = False) -> Summary:
    """Generate the dataset ``cfg`` into ``out`` (or finish an interrupted run); returns the summary.
    ``hide_seed``: the dataset records a commitment to ``cfg.seed``, never the seed (a hidden test split).

    ``progress(frames_done_now, frames_total_now)`` is called after every scene. Raises :class:`GenError`
    for unusable arguments or folders and :class:`ShardError` for a corrupted shard; nothing already
    written is overwritten in either case.
    """
    out = Path(out)
    if backend not in BACKENDS:
        raise GenError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "dask" and not scheduler:
        raise GenError("--backend dask needs --scheduler ADDRESS (e.g. tcp://host:8786)")
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise GenError(f"--workers must be >= 1, got {workers}")
    check_fits(cfg, out, 1 if backend == "dask" else workers)
    check_out(out)
    t0 = time.perf_counter()
    summary = Summary(scenes=cfg.scenes, rejected=dict.fromkeys(REJECT_REASONS, 0))
    plans = plan_shards(cfg)
    manifest_path = out / MANIFEST
    recorded: dict[str, str] = {}
    if manifest_path.exists():
        man = load_manifest(out)
        if not same_config(man.get("config", {}), cfg, hide_seed):
            diff = config_diff(man.get("config", {}), cfg, hide_seed)
            raise GenError(f"{out} holds a dataset made with other arguments ({diff}); "
                           "use another --out or the same arguments")
        recorded = {s["file"]: s["sha256"] for s in man["shards"]}
    work = out / ".work"
    work_cfg = work / "config.json"
    if work_cfg.exists() and not recorded:  # with a manifest, the run is complete: .work is only left over
        try:
            with open(work_cfg) as f:
                prev = json.load(f)["config"]
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as e:
            raise GenError(f"{work_cfg} cannot be read ({type(e).__name__}: {e}); it is truncated: delete the "
                           f"folder {work} to start this dataset over") from None
        if not same_config(prev, cfg, hide_seed):
            raise GenError(f"{out} holds an unfinished run with other arguments ({config_diff(prev, cfg, hide_seed)}); "
                           "re-run with those arguments to finish it, or use another --out")
    elif not recorded:
        stray = [p.name for p in out.iterdir() if p.name.endswith(".h5")]
        if stray:
            raise GenError(f"{out} already holds shards not made by this run ({', '.join(sorted(stray)[:3])}); "
                           "use an empty folder")
    # Which shards are done? Verify each against its recorded checksum.
    sidecars = work / "shards"
    done: set[str] = set()
    for p in plans:
        path = out / p.name
        side = sidecars / (p.name + ".json")
        want = recorded.get(p.name)
        if want is None and side.exists():
            with open(side) as f:
                want = json.load(f)["sha256"]
        if path.exists():
            if want is None:
                raise GenError(f"{path} exists but no checksum was recorded for it; use an empty folder")
            if sha256(path) != want:
                raise ShardError(f"{path} is corrupted (its checksum differs from the one recorded when it was "
                                 "written); delete it and re-run to regenerate it")
            done.add(p.name)
    if len(done) == len(plans) and recorded:
        if work.exists():  # a run killed between writing the manifest and removing its work folder
            with lock(work):
                shutil.rmtree(work)
        summary.nothing_to_do = True
        summary.bytes = sum((out / p.name).stat().st_size for p in plans)
        return summary
    work.mkdir(exist_ok=True)
    (work / "scenes").mkdir(exist_ok=True)
    sidecars.mkdir(exist_ok=True)
    with lock(work):
        if not work_cfg.exists():
            write_json_atomic(work_cfg, config_record(cfg, hide_seed))
        for tmp in list(out.glob("*.tmp")) + list((work / "scenes").glob("*.tmp")):
            tmp.unlink()
        _produce(cfg, out, work, plans, done, workers, backend, scheduler, summary, progress, hide_seed)
        gl = json.loads((work / "gl.json").read_text()) if (work / "gl.json").exists() else None
        write_manifest(cfg, out, plans, work, recorded_config(cfg, hide_seed), made_by(gl))
        shutil.rmtree(work)
    summary.seconds = time.perf_counter() - t0
    summary.bytes = sum((out / p.name).stat().st_size for p in plans)
    return summary


def _produce(cfg: GenConfig, out: Path, work: Path, plans: list[ShardPlan], done: set[str], workers: int,
             backend: str, scheduler: str | None, summary: Summary, progress: Callable[[int, int], None] | None,
             hide_seed: bool = False) -> None:
    cfg_dict = cfg.to_dict()  # the workers' (the real seed); the shards record recorded(cfg)
    shard_dict = recorded_config(cfg, hide_seed)
    todo_plans = [p for p in plans if p.name not in done]
    have: dict[int, bool] = {}
    for p in plans:
        if p.name in done:
            for i in p.scenes:  # scenes of finished shards: drop leftovers of a run killed after the rename
                scene_path(work, i).unlink(missing_ok=True)
    for p in todo_plans:
        for i in p.scenes:
            sp = scene_path(work, i)
            have[i] = sp.exists() and load_scene(sp, i) is not None
    missing = [i for p in todo_plans for i in p.scenes if not have[i]]

    def finish_ready() -> None:
        for p in list(todo_plans):
            if all(have[i] for i in p.scenes):
                _assemble(shard_dict, out, work, p)
                todo_plans.remove(p)

    finish_ready()
    total = len(missing) * cfg.frames
    frames = 0
    if progress and total:
        progress(0, total)
    source = run_local(cfg_dict, missing, workers) if backend == "local" else run_dask(cfg_dict, missing, scheduler or "")
    gl_path = work / "gl.json"
    for rec in source:
        if "gl" in rec.stats and not gl_path.exists():
            write_json_atomic(gl_path, rec.stats["gl"])
        save_scene(scene_path(work, rec.index), rec)
        have[rec.index] = True
        summary.scenes_generated += 1
        summary.frames_generated += len(rec.frames)
        for k, v in rec.rejected.items():
            summary.rejected[k] = summary.rejected.get(k, 0) + v
        summary.peak_worker_rss_mb = max(summary.peak_worker_rss_mb, float(rec.stats.get("peak_rss_mb", 0.0)))
        frames += len(rec.frames)
        if progress:
            progress(frames, total)
        finish_ready()
    if todo_plans:
        raise RuntimeError(f"internal error: shards left unfinished: {[p.name for p in todo_plans]}")


def _assemble(cfg_dict: dict[str, Any], out: Path, work: Path, p: ShardPlan) -> None:
    recs = []
    for i in p.scenes:
        rec = load_scene(scene_path(work, i), i)
        if rec is None:
            raise RuntimeError(f"scene {i} vanished from {work}")
        recs.append(rec)
    tmp = out / (p.name + ".tmp")
    write_shard(tmp, recs, cfg_dict, p.split, p.k)
    info = {"file": p.name, "split": p.split, "shard": p.k, "scenes": [p.scenes.start, p.scenes.stop],
            "sha256": sha256(tmp), "content": shard_content(tmp), "bytes": tmp.stat().st_size,
            "rejected": {k: sum(r.rejected[k] for r in recs) for k in recs[0].rejected},
            "biomes": tally(r.biome for r in recs), "lighting": tally(r.lighting for r in recs),
            "underwater_frames": int(sum(int(r.underwater.sum()) for r in recs))}
    write_json_atomic(work / "shards" / (p.name + ".json"), info)
    os.replace(tmp, out / p.name)
    for i in p.scenes:
        scene_path(work, i).unlink(missing_ok=True)
    log.info("wrote %s (%d scenes)", p.name, len(recs))


__all__ = ["GenError", "ShardError", "Summary", "generate", "plan_shards", "scene_task"]
