"""``generate(cfg, out)``: make (or finish) a dataset, locally or on a Dask cluster. The CLI wraps this.

Crash safety: every scene a worker finishes is saved under ``out/.work/scenes`` (temporary name, then
rename); when all scenes of a shard are there, the shard is written as ``NAME.h5.tmp``, its checksum is
recorded in ``.work/shards/NAME.json``, and only then is it renamed to ``NAME.h5``. A run killed at any
point therefore loses at most the scenes in flight, and a re-run with the same arguments picks up the rest.
The manifest is written last, and ``.work`` is removed.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import shutil
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcloc.errors import McLocError
from worldgen.pose import camera_record

from .config import GenConfig
from .scene import REJECT_REASONS, SceneRecord, make_scene
from .scene_file import SUFFIX as SCENE_SUFFIX
from .scene_file import load_scene, save_scene
from .shards import MANIFEST, ShardError, generator_version, load_manifest, sha256, shard_name, write_json_atomic, write_shard

log = logging.getLogger("mcloc.gen")


SCHEDULER_TIMEOUT_S = 10


class GenError(McLocError):
    """Bad input or an output folder that cannot be used as asked (the CLI exits with code 2)."""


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


# -- workers ------------------------------------------------------------------------------------
_local = threading.local()


def _renderer(cfg: GenConfig) -> Any:
    r = getattr(_local, "renderer", None)
    if r is None or r.config != cfg.render:
        if r is not None:
            r.close()
        from worldgen import Renderer

        r = _local.renderer = Renderer(cfg.render)
    return r


def scene_task(cfg_dict: dict[str, Any], index: int, single_thread_gl: bool = True) -> SceneRecord:
    """Make one scene in this process, reusing its renderer (picklable: local pool and Dask workers).

    With ``single_thread_gl``, Mesa's CPU rasterizer runs in the calling thread (``LP_NUM_THREADS=0``)
    unless the user set it: the workers already fill the cores, and handing work to rasterizer threads
    cost 20% here (docs/performance.md). It has no effect on a GPU.
    """
    if single_thread_gl:
        os.environ.setdefault("LP_NUM_THREADS", "0")
    cfg = GenConfig.from_dict(cfg_dict)
    return make_scene(cfg, index, _renderer(cfg))


def _run_local(cfg_dict: dict[str, Any], todo: list[int], workers: int) -> Iterator[SceneRecord]:
    if workers <= 1:
        for i in todo:
            yield scene_task(cfg_dict, i, single_thread_gl=False)
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from worldgen.glplatform import select_platform

    select_platform()  # probe once here; the workers inherit the choice through the environment

    # spawn, not fork: GL contexts and forked processes do not mix.
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
        pending, it = set(), iter(todo)
        for i in it:  # keep a bounded queue so finished scenes are written while others render
            pending.add(ex.submit(scene_task, cfg_dict, i))
            if len(pending) >= 2 * workers:
                break
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()
                nxt = next(it, None)
                if nxt is not None:
                    pending.add(ex.submit(scene_task, cfg_dict, nxt))


def _run_dask(cfg_dict: dict[str, Any], todo: list[int], scheduler: str) -> Iterator[SceneRecord]:
    from distributed import Client, as_completed

    try:
        client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
    except (OSError, TimeoutError) as e:
        raise GenError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({e})") from None
    with client:
        futs = [client.submit(scene_task, cfg_dict, i, pure=False) for i in todo]
        for fut in as_completed(futs):
            rec = fut.result()
            fut.release()
            yield rec


# -- the job ------------------------------------------------------------------------------------
def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise GenError(f"--out {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise GenError(f"--out {out}: cannot create the folder ({e.strerror})") from e
    if not os.access(out, os.W_OK | os.X_OK):
        raise GenError(f"--out {out} is not writable")


def _config_record(cfg: GenConfig) -> dict[str, Any]:
    return {"config": cfg.to_dict(), "format": "mcloc-walk"}


def _same_config(a: dict[str, Any], cfg: GenConfig) -> bool:
    return json.loads(json.dumps(a)) == json.loads(json.dumps(cfg.to_dict()))


def _config_diff(a: dict[str, Any], cfg: GenConfig) -> str:
    b = json.loads(json.dumps(cfg.to_dict()))
    diffs = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            diffs.append(f"{k}: folder has {a.get(k)!r}, asked {b.get(k)!r}")
    return "; ".join(diffs[:5])


@contextlib.contextmanager
def _lock(work: Path) -> Iterator[None]:
    f = open(work / "lock", "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError as e:
        f.close()
        raise GenError(f"another mcloc-gen is writing into {work.parent}") from e
    try:
        yield
    finally:
        fcntl.flock(f, fcntl.LOCK_UN)
        f.close()


def generate(cfg: GenConfig, out: Path | str, workers: int | None = None, backend: str = "local",
             scheduler: str | None = None, progress: Callable[[int, int], None] | None = None) -> Summary:
    """Generate the dataset ``cfg`` into ``out`` (or finish an interrupted run); returns the summary.

    ``progress(frames_done_now, frames_total_now)`` is called after every scene. Raises :class:`GenError`
    for unusable arguments or folders and :class:`ShardError` for a corrupted shard; nothing already
    written is overwritten in either case.
    """
    out = Path(out)
    if backend not in ("local", "dask"):
        raise GenError(f"--backend must be 'local' or 'dask', got {backend!r}")
    if backend == "dask" and not scheduler:
        raise GenError("--backend dask needs --scheduler ADDRESS (e.g. tcp://host:8786)")
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise GenError(f"--workers must be >= 1, got {workers}")
    _check_out(out)
    t0 = time.perf_counter()
    summary = Summary(scenes=cfg.scenes, rejected=dict.fromkeys(REJECT_REASONS, 0))
    plans = plan_shards(cfg)
    manifest_path = out / MANIFEST
    recorded: dict[str, str] = {}
    if manifest_path.exists():
        man = load_manifest(out)
        if not _same_config(man.get("config", {}), cfg):
            raise GenError(f"{out} holds a dataset made with other arguments ({_config_diff(man.get('config', {}), cfg)}); "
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
        if not _same_config(prev, cfg):
            raise GenError(f"{out} holds an unfinished run with other arguments ({_config_diff(prev, cfg)}); "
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
            with _lock(work):
                shutil.rmtree(work)
        summary.nothing_to_do = True
        summary.bytes = sum((out / p.name).stat().st_size for p in plans)
        return summary
    work.mkdir(exist_ok=True)
    (work / "scenes").mkdir(exist_ok=True)
    sidecars.mkdir(exist_ok=True)
    with _lock(work):
        if not work_cfg.exists():
            write_json_atomic(work_cfg, _config_record(cfg))
        for tmp in list(out.glob("*.tmp")) + list((work / "scenes").glob("*.tmp")):
            tmp.unlink()
        _produce(cfg, out, work, plans, done, workers, backend, scheduler, summary, progress)
        _write_manifest(cfg, out, plans, work)
        shutil.rmtree(work)
    summary.seconds = time.perf_counter() - t0
    summary.bytes = sum((out / p.name).stat().st_size for p in plans)
    return summary


def _scene_path(work: Path, i: int) -> Path:
    return work / "scenes" / f"{i:08d}{SCENE_SUFFIX}"


def _produce(cfg: GenConfig, out: Path, work: Path, plans: list[ShardPlan], done: set[str], workers: int,
             backend: str, scheduler: str | None, summary: Summary, progress: Callable[[int, int], None] | None) -> None:
    cfg_dict = cfg.to_dict()
    todo_plans = [p for p in plans if p.name not in done]
    have: dict[int, bool] = {}
    for p in plans:
        if p.name in done:
            for i in p.scenes:  # scenes of finished shards: drop leftovers of a run killed after the rename
                _scene_path(work, i).unlink(missing_ok=True)
    for p in todo_plans:
        for i in p.scenes:
            sp = _scene_path(work, i)
            have[i] = sp.exists() and load_scene(sp, i) is not None
    missing = [i for p in todo_plans for i in p.scenes if not have[i]]

    def finish_ready() -> None:
        for p in list(todo_plans):
            if all(have[i] for i in p.scenes):
                _assemble(cfg_dict, out, work, p)
                todo_plans.remove(p)

    finish_ready()
    total = len(missing) * cfg.frames
    frames = 0
    if progress and total:
        progress(0, total)
    source = _run_local(cfg_dict, missing, workers) if backend == "local" else _run_dask(cfg_dict, missing, scheduler or "")
    for rec in source:
        save_scene(_scene_path(work, rec.index), rec)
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
        rec = load_scene(_scene_path(work, i), i)
        if rec is None:
            raise RuntimeError(f"scene {i} vanished from {work}")
        recs.append(rec)
    tmp = out / (p.name + ".tmp")
    write_shard(tmp, recs, cfg_dict, p.split, p.k)
    info = {"file": p.name, "split": p.split, "shard": p.k, "scenes": [p.scenes.start, p.scenes.stop],
            "sha256": sha256(tmp), "bytes": tmp.stat().st_size,
            "rejected": {k: sum(r.rejected[k] for r in recs) for k in recs[0].rejected},
            "biomes": _count(r.biome for r in recs), "lighting": _count(r.lighting for r in recs),
            "underwater_frames": int(sum(int(r.underwater.sum()) for r in recs))}
    write_json_atomic(work / "shards" / (p.name + ".json"), info)
    os.replace(tmp, out / p.name)
    for i in p.scenes:
        _scene_path(work, i).unlink(missing_ok=True)
    log.info("wrote %s (%d scenes)", p.name, len(recs))


def _count(items: Any) -> dict[str, int]:
    return dict(sorted(Counter(items).items()))


def _write_manifest(cfg: GenConfig, out: Path, plans: list[ShardPlan], work: Path) -> None:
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
    man = {"format": "mcloc-walk", "format_version": 1, "generator_version": generator_version(),
           "config": cfg.to_dict(), "frames_per_scene": cfg.frames, "splits": splits, "shards": shards,
           "rejected": rejected, "bytes": sum(s["bytes"] for s in shards),
           "camera": camera_record(cfg.size, cfg.render.fov)}
    write_json_atomic(out / MANIFEST, man)


__all__ = ["GenError", "ShardError", "Summary", "generate", "plan_shards", "scene_task"]
