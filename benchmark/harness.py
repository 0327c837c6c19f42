"""``run(...)``: score a localizer on the protocol's episodes; the ``mcloc-bench run`` CLI wraps this.

Results go to ``OUT/<model name>/``: ``results.json`` (:mod:`benchmark.results`), ``table.md``,
``table.csv`` and ``figures/``. Scored episodes are appended to ``partial.jsonl`` as they finish; an
interrupted run leaves no results file and a re-run with the same arguments resumes from the episodes
already scored. How the work flows between the plugin and the harness's worker process: :mod:`benchmark.pipeline`.
"""

from __future__ import annotations

import inspect
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcloc.devices import check_device
from mcloc.errors import McLocError
from mcloc.files import folder_lock, make_folder, not_a_file
from mcloc.precision import cpu_model
from mcloc.signals import stop_words
from walker.shards import sha256

from .api import Localizer, LocalizerError
from .calls import Caller, stop_noted
from .episodes import DEFAULT_CONTEXTS, DEFAULT_IMAGE_SIZE, DEFAULT_SEED, PROTOCOL, EpisodeSource, EpisodeSpec
from .hosts import PluginSpec
from .pipeline import HostPlan, Job, batch_plan, execute
from .registry import GROUP, resolve
from .results import RESULTS_VERSION, ModelInfo, PartialLog, Results, ResultsError, RunHeader, metric_info, now
from .search import DEFAULT_MODE, MODES

MAX_CALL_TIMEOUT = 7 * 24 * 3600  # seconds: longer limits overflow the wait's timer and mean no limit at all


class BenchError(McLocError):
    """Bad arguments or an output folder holding another run (the CLI exits with code 2)."""


class Interrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C (SIGINT) or SIGTERM: what was scored is in ``partial``, and the same call resumes
    it; ``exit_code``: 128 + the signal's number, for a CLI."""

    def __init__(self, partial: Path):
        word, self.exit_code = stop_words()
        super().__init__(f"{word}: the episodes scored so far are kept in {partial}; rerun the same command to "
                         "resume")
        self.partial = partial


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("mcloc", "numpy", "torch", "h5py"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "absent"
    return out


def _package_of(cls: type) -> tuple[str | None, str | None]:
    """The installed distribution providing ``cls``'s module, and its version (None for a loose file)."""
    from importlib.metadata import PackageNotFoundError, entry_points, packages_distributions, version

    top = cls.__module__.split(".")[0]
    # a registered plugin's entry point names its distribution (fast): the one naming this class, else one
    # from the same top-level package
    mine = f"{cls.__module__}:{cls.__qualname__}"
    same = [ep for ep in entry_points(group=GROUP) if ep.dist is not None and ep.value.split(".")[0].split(":")[0] == top]
    if same:
        ep = next((e for e in same if e.value == mine), same[0])
        return ep.dist.name, ep.dist.version
    dists = packages_distributions().get(top)  # reads every installed distribution's file list (~0.1 s)
    if not dists:
        return None, None
    try:
        return dists[0], version(dists[0])
    except PackageNotFoundError:
        return dists[0], None


def make_localizer(model: str, config: dict[str, Any] | None = None, device: str = "cpu",
                   checkpoint: Path | str | None = None) -> Localizer:
    """Resolve ``model`` (name, module:Class or file.py:Class) and build it with ``config`` on ``device``
    (``cuda:N`` keeps its index)."""
    check_device(device, BenchError)
    cls = resolve(model)
    try:
        loc = cls(config=config, device=device)
    except TypeError as e:
        if inspect.isabstract(cls):
            raise LocalizerError(f"model {model!r} is incomplete: {e}") from e
        raise
    if checkpoint is None:
        checkpoint = loc.default_checkpoint()
        if checkpoint is None and cls.requires_checkpoint:
            raise BenchError(cls.checkpoint_help())
    elif why := not_a_file(checkpoint, "checkpoint file"):
        raise BenchError(f"--checkpoint {checkpoint} {why}")
    if checkpoint is not None:
        loc.load_checkpoint(Path(checkpoint))
        loc.checkpoint_path = Path(checkpoint)
    return loc


def _check_args(data: Path, out: Path, batch_size: int, episodes: int | None, search: str, figures: int,
                seed: int = DEFAULT_SEED, contexts: tuple[int, ...] = DEFAULT_CONTEXTS,
                call_timeout: float | None = None, workers: int | None = None) -> None:
    if not 0 <= seed < 2**63:
        raise BenchError(f"--seed must be in [0, 2^63), got {seed}")
    if not contexts or any(k < 1 for k in contexts):
        raise BenchError(f"--contexts must be positive integers, got {','.join(map(str, contexts))}")
    if len(set(contexts)) != len(contexts):
        raise BenchError(f"--contexts names a context size twice: {','.join(map(str, contexts))}")
    if call_timeout is not None and not (0 < call_timeout <= MAX_CALL_TIMEOUT):
        raise BenchError(f"--call-timeout must be a positive number of seconds, at most {MAX_CALL_TIMEOUT} (a week), "
                         f"got {call_timeout}")
    if batch_size < 1:
        raise BenchError(f"--batch-size must be >= 1, got {batch_size}")
    if episodes is not None and episodes < 1:
        raise BenchError(f"--episodes must be >= 1, got {episodes}")
    if search not in MODES:
        raise BenchError(f"--search must be one of {', '.join(MODES)}, got {search!r}")
    if workers is not None and workers < 1:
        raise BenchError(f"--workers must be >= 1, got {workers}")
    if figures < 0:
        raise BenchError(f"--figures must be >= 0, got {figures}")
    if out.exists() and not out.is_dir():
        raise BenchError(f"--out {out} is a file, not a folder")
    if not (data / "manifest.json").exists():
        raise BenchError(f"--data {data}: not a dataset folder (no manifest.json)")


def describe(model: str, loc: Localizer) -> ModelInfo:
    """What a run records of the plugin ``model`` built as ``loc``: its class, package, resolved config, device and
    checkpoint (with its sha256)."""
    cls = type(loc)
    package, package_version = _package_of(cls)
    ck = loc.checkpoint_path
    return ModelInfo(spec=model, name=loc.name, kind=loc.kind, target=f"{cls.__module__}:{cls.__qualname__}",
                     package=package, package_version=package_version, config=loc.config, device=loc.device,
                     checkpoint=str(ck) if ck else None, checkpoint_sha256=sha256(ck) if ck else None,
                     checkpoint_trained_on=loc.checkpoint_fingerprint() if ck else None)


def _header(info: ModelInfo, src: EpisodeSource, seed: int, contexts: tuple[int, ...], episodes: int | None,
            image_size: int, search: str) -> RunHeader:
    return RunHeader(results_version=RESULTS_VERSION, protocol=PROTOCOL, dataset=src.describe(), model=info,
                     seed=seed, contexts=list(contexts), episodes_per_context=episodes, image_size=image_size,
                     search=search if info.kind == "generative" else None)


def _open_run(run_dir: Path, header: RunHeader) -> tuple[Path, PartialLog | None]:
    """results.json's path, and the partial log to resume (None when the same run is already finished)."""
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
        return results_path, PartialLog(run_dir / "partial.jsonl", header)
    except ResultsError as e:
        raise BenchError(str(e)) from e


def run(model: str, data: Path | str = "data", out: Path | str = "results", contexts: tuple[int, ...] = DEFAULT_CONTEXTS,
        episodes: int | None = None, device: str = "cpu", checkpoint: Path | str | None = None,
        config: dict[str, Any] | None = None, batch_size: int | None = None, search: str = DEFAULT_MODE,
        seed: int = DEFAULT_SEED, image_size: int = DEFAULT_IMAGE_SIZE, figures: int = 4, chunk: int | None = None,
        use_cache: bool = True, progress: Callable[[int, int], None] | None = None,
        call_timeout: float | None = None, workers: int | None = None, backend: str = "local",
        scheduler: str | None = None, threads_per_worker: int = 1) -> Path:
    """Benchmark ``model`` on ``data``'s test split; returns the path of ``results.json``. ``call_timeout``:
    seconds one batch's plugin output may take, past which the run stops with the plugin's error (resumable).
    ``batch_size``: episodes per plugin call (None: :func:`default_batch`).
    ``workers``: a generative model's x, y search processes (None: one per core, or 1 on a GPU); with
    ``backend="dask"``, the LocalCluster's worker processes when no ``scheduler`` address is given.
    ``threads_per_worker``: BLAS/OpenMP threads of each local search process (1: ``perf/search_procs.py``
    measured processes of one thread faster than threads; results depend on it only through the plugin's
    own arithmetic)."""
    data = Path(data)
    if backend not in ("local", "dask"):
        raise BenchError(f"--backend must be local or dask, got {backend!r}")
    if scheduler is not None and backend != "dask":
        raise BenchError("--scheduler needs --backend dask")
    if scheduler is not None and workers is not None:
        raise BenchError("--workers has no effect with --scheduler (the cluster's workers do the work): drop it")
    if scheduler is not None:
        from mcloc.dask_client import check_scheduler_address

        check_scheduler_address(scheduler, BenchError)
    batch = 1 if batch_size is None else batch_size
    _check_args(data, Path(out), batch, episodes, search, figures, seed, tuple(contexts), call_timeout,
                workers)
    t_start = time.perf_counter()
    client = None
    try:
        if backend == "dask":
            # the plugin is built on a worker, never here: its device (and what its config resolves to there) is
            # the workers', so a run sent from a login node without a GPU can still use --device cuda
            from .dask_backend import connect, describe_on_cluster

            check_device(device, BenchError, here=False)
            client = connect(scheduler, workers)
            info, spec = describe_on_cluster(client, model, config, device, checkpoint)
            box: list[Localizer] = []
        else:
            loc = make_localizer(model, config, device, checkpoint)
            info = describe(model, loc)
            spec = PluginSpec(model, dict(loc.config), device, info.checkpoint)
            box = [loc]
            # nothing of the episodes is a local of this frame, which stays on the stack beside the plugin; nor the
            # plugin, which _run_locked releases where other processes do the scoring
            del loc
        run_dir = Path(out) / info.name
        make_folder(run_dir, BenchError)
        if batch_size is None:
            batch_size = default_batch(info.kind, device)
        with folder_lock(run_dir, "mcloc-bench run"):
            try:
                with stop_noted():
                    return _run_locked(info, spec, box, client, run_dir,
                                       _Args(data, tuple(contexts), episodes, seed, image_size, use_cache, figures,
                                             batch_size, search, chunk, call_timeout, workers, threads_per_worker),
                                       progress, t_start)
            except KeyboardInterrupt:
                raise Interrupted(run_dir / "partial.jsonl") from None
    finally:
        if client is not None:
            from .dask_backend import close

            close(client)


DISCRIMINATIVE_BATCH = 16
GENERATIVE_BATCH_GPU = 4


def default_batch(kind: str, device: str) -> int:
    """Episodes per plugin call: 16 for a discriminative model; for a generative one, 1 on the CPU, because the
    refined search asks each episode for its own candidates and a call holds, per episode, as many as the
    batch's most demanding episode asks for (the others are padded, and the padding costs what a candidate
    does; docs/benchmark.md); on a GPU, :data:`GENERATIVE_BATCH_GPU` (larger calls; not measured there)."""
    if kind != "generative":
        return DISCRIMINATIVE_BATCH
    return GENERATIVE_BATCH_GPU if device.startswith("cuda") else 1


def default_workers(device: str) -> int:
    """x, y search processes: one per core this process may use (one thread each), or one on a GPU."""
    import os

    if device != "cpu":
        return 1
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@dataclass(frozen=True)
class _Args:
    """What :func:`run` was asked, handed to the locked part."""

    data: Path
    contexts: tuple[int, ...]
    episodes: int | None
    seed: int
    image_size: int
    use_cache: bool
    figures: int
    batch_size: int
    search: str
    chunk: int | None
    call_timeout: float | None
    workers: int | None
    threads: int


def _release(box: list[Localizer]) -> None:
    """Drop this process's plugin instance, the one in ``box`` (the searches and Dask workers load their own),
    with what it holds on a GPU: a generative run's calling process only coordinates."""
    import gc
    import sys

    box.clear()
    gc.collect()
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.empty_cache()


def _run_locked(info: ModelInfo, spec: PluginSpec, box: list[Localizer], client: Any, run_dir: Path, a: _Args,
                progress: Callable[[int, int], None] | None, t_start: float) -> Path:
    contexts, figures, search = a.contexts, a.figures, a.search
    generative = info.kind == "generative"
    src = EpisodeSource(a.data, image_size=a.image_size, use_cache=a.use_cache)
    specs = src.specs(contexts, a.seed, a.episodes)
    header = _header(info, src, a.seed, contexts, a.episodes, a.image_size, search)
    results_path, log = _open_run(run_dir, header)
    if log is None:
        return results_path
    todo = [s for s in specs if s.key() not in log.done]
    figure_specs = [s for s in specs if s.k == max(contexts)][:figures]
    parts = batch_plan(todo, a.batch_size)
    redo = [s for s in figure_specs if s.key() in log.done]  # scored before a resume: their maps are re-made
    if redo:
        parts.append(redo)
    job = Job(name=info.name, src=src, header=header, log=log, specs=specs, parts=parts, figure_specs=figure_specs,
              generative=generative, finish=_finish, results_path=results_path, todo=len(todo),
              t_start=t_start)
    del src, log, specs, parts, todo, figure_specs, redo  # the worker has them: none stays beside the plugin
    if client is not None:
        from .dask_backend import execute_dask

        return execute_dask(job, spec, search, a.chunk, a.call_timeout, client, progress)
    runner: Caller | HostPlan
    if generative:  # the searches run in hosts of their own (benchmark.hosts), each loading the plugin
        _release(box)
        runner = HostPlan(spec, search, a.chunk, a.call_timeout, a.workers or default_workers(spec.device), a.threads)
    else:
        runner = Caller(box.pop(), search, a.chunk, a.call_timeout)
    del a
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
    from mcloc.files import write_text_atomic

    from .report import markdown_table, write_csv, write_figures

    write_text_atomic(run_dir / "table.md", markdown_table(results))
    write_csv(run_dir / "table.csv", results)
    if figure_specs:
        _, tgt_images = src.images(figure_specs)
        write_figures(run_dir / "figures", results.header.model.name, figure_specs, tgt_images, src.poses(figure_specs),
                      [figure_maps[s.key()] for s in figure_specs], [log.done[s.key()] for s in figure_specs])


def _components(records: list[dict[str, Any]]) -> dict[str, bool]:
    r = records[0] if records else {}
    return {"xy": "xy_est" in r, "z": "z_est" in r, "yaw": "yaw_est" in r, "pitch": "pitch_est" in r}
