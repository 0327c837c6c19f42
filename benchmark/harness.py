"""``run(...)``: score a localizer on the protocol's episodes; the ``mcloc-bench run`` CLI wraps this.

Results go to ``OUT/<model name>/``: ``results.json`` (:mod:`benchmark.results`), ``table.md``,
``table.csv`` and ``figures/``. Scored episodes are appended to ``partial.jsonl`` as they finish; an
interrupted run leaves no results file and a re-run with the same arguments resumes from the episodes
already scored. How the work flows between the plugin and the harness's worker process: :mod:`benchmark.pipeline`.
"""

from __future__ import annotations

import gc
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from mcloc.devices import check_device
from mcloc.files import folder_lock, make_folder, write_text_atomic
from mcloc.precision import cpu_model
from mcloc.signals import stop_words

from .api import Localizer
from .calls import Caller, stop_noted
from .config import BenchConfig
from .dask_backend import close, connect, describe_on_cluster, execute_dask
from .episodes import PROTOCOL, EpisodeSource, EpisodeSpec
from .hosts import describe_in_host
from .pipeline import HostPlan, Job, batch_plan, execute
from .plugins import (
    BenchError,
    PluginSpec,
    default_batch,
    default_workers,
    describe,
    described_elsewhere,
    make_localizer,
)
from .report import markdown_table, write_csv, write_figures
from .results import RESULTS_VERSION, ModelInfo, PartialLog, Results, ResultsError, RunHeader, metric_info, now
from .sandbox import check_available

__all__ = ["BenchConfig", "BenchError", "Interrupted", "make_localizer", "run"]


class Interrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C (SIGINT) or SIGTERM: what was scored is in ``partial``, and the same call resumes
    it; ``exit_code``: 128 + the signal's number, for a CLI."""

    def __init__(self, partial: Path):
        word, self.exit_code = stop_words()
        super().__init__(f"{word}: the episodes scored so far are kept in {partial}; rerun the same command to "
                         "resume")
        self.partial = partial


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("mcloc", "numpy", "torch", "h5py"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "absent"
    return out


def _header(info: ModelInfo, src: EpisodeSource, cfg: BenchConfig) -> RunHeader:
    return RunHeader(results_version=RESULTS_VERSION, protocol=PROTOCOL, dataset=src.describe(), model=info,
                     seed=cfg.seed, contexts=list(cfg.contexts), episodes_per_context=cfg.episodes,
                     image_size=cfg.image_size, search=cfg.search.mode if info.kind == "generative" else None,
                     sandbox=cfg.box.record() if cfg.box is not None else None)


def _open_run(run_dir: Path, header: RunHeader, started: float) -> tuple[Path, PartialLog | None]:
    """results.json's path, and the partial log to resume (None when the same run is already finished);
    ``started``: when this part of the run began (``time.perf_counter()``)."""
    results_path = run_dir / "results.json"
    if results_path.exists():
        try:
            old = Results.load(results_path)
        except ResultsError as e:
            raise BenchError(f"{results_path} holds something else ({e}); use another --out or remove it") from e
        if old.header.identity() == header.identity():
            return results_path, None
        raise BenchError(f"{results_path} holds a run with other arguments; use another --out or remove it")
    try:
        return results_path, PartialLog(run_dir / "partial.jsonl", header, started)
    except ResultsError as e:
        raise BenchError(str(e)) from e


def run(cfg: BenchConfig, progress: Callable[[int, int], None] | None = None) -> Path:
    """Benchmark ``cfg.model`` on ``cfg.data``'s test split (:class:`~benchmark.config.BenchConfig` says what each
    setting means); returns the path of ``results.json``. ``progress(done, total)`` is called as episodes are
    scored. Bad settings raise :class:`BenchError` before anything is written."""
    cfg.check()
    if cfg.box is not None:
        check_available(cfg.box)  # never a run without the sandbox it was asked for
    t_start = time.perf_counter()
    client = None
    try:
        box: list[Localizer] = []
        if cfg.backend == "dask":
            # the plugin is built on a worker, never here: its device (and what its config resolves to there) is
            # the workers', so a run sent from a login node without a GPU can still use --device cuda
            check_device(cfg.device, BenchError, here=False)
            client = connect(cfg.scheduler, cfg.workers)
            info, spec = describe_on_cluster(client, cfg.model, cfg.config, cfg.device, cfg.checkpoint, cfg.box)
        elif cfg.box is not None:  # the plugin's code runs in sandboxed hosts only, never here
            check_device(cfg.device, BenchError)
            ck = None if cfg.checkpoint is None else str(cfg.checkpoint)
            info = describe_in_host(PluginSpec(cfg.model, dict(cfg.config), cfg.device, ck), cfg.box)
            info, spec = described_elsewhere(info, cfg.model, ck, cfg.model, cfg.device)
        else:
            loc = make_localizer(cfg.model, cfg.config, cfg.device, cfg.checkpoint)
            info = describe(cfg.model, loc)
            spec = PluginSpec(cfg.model, dict(loc.config), cfg.device, info.checkpoint)
            box.append(loc)
            # nothing of the episodes is a local of this frame, which stays on the stack beside the plugin; nor the
            # plugin, which _run_locked releases where other processes do the scoring
            del loc
        run_dir = cfg.out / info.name
        make_folder(run_dir, BenchError)
        if cfg.batch_size is None:
            cfg = replace(cfg, batch_size=default_batch(info.kind, cfg.device))
        with folder_lock(run_dir, "mcloc-bench run"):
            try:
                with stop_noted():
                    return _run_locked(info, spec, box, client, run_dir, cfg, progress, t_start)
            except KeyboardInterrupt:
                raise Interrupted(run_dir / "partial.jsonl") from None
    finally:
        if client is not None:
            close(client)


def _release(box: list[Localizer]) -> None:
    """Drop this process's plugin instance, the one in ``box`` (the searches and Dask workers load their own),
    with what it holds on a GPU: a generative run's calling process only coordinates."""
    box.clear()
    gc.collect()
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.empty_cache()


def _run_locked(info: ModelInfo, spec: PluginSpec, box: list[Localizer], client: Any, run_dir: Path,
                cfg: BenchConfig, progress: Callable[[int, int], None] | None, t_start: float) -> Path:
    contexts, figures = cfg.contexts, cfg.figures
    generative = info.kind == "generative"
    src = EpisodeSource(cfg.data, image_size=cfg.image_size, use_cache=cfg.use_cache)
    specs = src.specs(contexts, cfg.seed, cfg.episodes)
    header = _header(info, src, cfg)
    results_path, log = _open_run(run_dir, header, t_start)
    if log is None:
        return results_path
    todo = [s for s in specs if s.key() not in log.done]
    figure_specs = [s for s in specs if s.k == max(contexts)][:figures]
    parts = batch_plan(todo, cfg.batch_size or 1)
    redo = [s for s in figure_specs if s.key() in log.done]  # scored before a resume: their maps are re-made
    if redo:
        parts.append(redo)
    job = Job(name=info.name, src=src, header=header, log=log, specs=specs, parts=parts, figure_specs=figure_specs,
              generative=generative, finish=_finish, results_path=results_path, todo=len(todo),
              t_start=t_start)
    del src, log, specs, parts, todo, figure_specs, redo  # the worker has them: none stays beside the plugin
    if client is not None:
        return execute_dask(job, spec, cfg.search, client, progress, sandbox=cfg.box)
    runner: Caller | HostPlan
    if generative or cfg.box is not None:  # in hosts of their own (benchmark.hosts), each loading the plugin
        _release(box)
        runner = HostPlan(spec, cfg.search, cfg.workers or default_workers(spec.device), generative, cfg.box)
    else:
        runner = Caller(box.pop(), cfg.search)
    return execute(runner, job, progress)


def _finish(job: Job, per_context: dict[str, Any], figure_maps: dict[str, Any], plugin_timing: dict[str, Any]) -> Path:
    """In the worker: results.json and the reports, then the partial log goes."""
    specs, header, log, todo = job.specs, job.header, job.log, job.todo
    records = [log.done[s.key()] for s in specs]
    total = time.perf_counter() - job.t_start
    model_s = plugin_timing["model_s"]
    parallel = plugin_timing.get("processes", 1) > 1  # the plugin's seconds are summed over its processes
    timing = {"total_s": total, "model_s": model_s, "harness_s": None if parallel else total - model_s,
              "episodes_scored_now": todo, "model_s_per_episode": model_s / max(todo, 1),
              "parts": log.parts, "total_s_all_parts": log.all_parts_s(total),
              "plugin_processes": plugin_timing.get("processes", 1), "cpu": cpu_model(), "cores": os.cpu_count()}
    if job.generative:
        timing["candidates"] = plugin_timing["candidates"]
        timing["candidates_per_s"] = (plugin_timing["candidates"] / plugin_timing["search_s"]
                                      if plugin_timing["search_s"] else None)
    results = Results(header=header, created=now(), versions=_versions(), metrics=metric_info(),
                      components=_components(records),
                      per_context={str(k): per_context[str(k)] for k in header.contexts},
                      episodes=records, timing=timing)
    _write_reports(job.results_path.parent, results, job.src, job.figure_specs, figure_maps, log)
    results.write(job.results_path, [log.encoded[s.key()] for s in specs])
    log.remove()
    return job.results_path


def _write_reports(run_dir: Path, results: Results, src: EpisodeSource, figure_specs: list[EpisodeSpec],
                   figure_maps: dict[str, Any], log: PartialLog) -> None:
    write_text_atomic(run_dir / "table.md", markdown_table(results))
    write_csv(run_dir / "table.csv", results)
    if figure_specs:
        _, tgt_images = src.images(figure_specs)
        write_figures(run_dir / "figures", results.header.model.name, figure_specs, tgt_images, src.poses(figure_specs),
                      [figure_maps[s.key()] for s in figure_specs], [log.done[s.key()] for s in figure_specs])


def _components(records: list[dict[str, Any]]) -> dict[str, bool]:
    r = records[0] if records else {}
    return {"xy": "xy_est" in r, "z": "z_est" in r, "yaw": "yaw_est" in r, "pitch": "pitch_est" in r}
