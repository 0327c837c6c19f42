"""Where scenes are made: in this process, a local pool of spawned processes, or a Dask cluster. Each backend
yields finished :class:`~walker.scene.SceneRecord` objects; which process made a scene never changes its bytes."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from typing import Any

from mcloc.dask_client import connect_scheduler
from worldgen import Renderer
from worldgen.glplatform import select_platform

from .config import GenConfig
from .job import GenError
from .scene import SceneRecord, make_scene

_local = threading.local()


def _renderer(cfg: GenConfig) -> Any:
    r = getattr(_local, "renderer", None)
    if r is None or r.config != cfg.render:
        if r is not None:
            r.close()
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
    renderer = _renderer(cfg)
    rec = make_scene(cfg, index, renderer)
    rec.stats["gl"] = renderer.gl_info  # the manifest's record of what rendered the dataset
    return rec


def run_local(cfg_dict: dict[str, Any], todo: list[int], workers: int) -> Iterator[SceneRecord]:
    if workers <= 1:
        for i in todo:
            yield scene_task(cfg_dict, i, single_thread_gl=False)
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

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


def run_dask(cfg_dict: dict[str, Any], todo: list[int], scheduler: str) -> Iterator[SceneRecord]:
    from distributed import as_completed

    with connect_scheduler(scheduler, GenError, "mcloc-gen") as client:
        futs = [client.submit(scene_task, cfg_dict, i, pure=False) for i in todo]
        for fut in as_completed(futs):
            rec = fut.result()
            fut.release()
            yield rec
