"""``mcloc-bench run --backend dask``: a run's batches spread over the workers of a Dask cluster.

Each task is one batch's work of one kind: the x, y search, the yaw search (generative) or ``localize``
(discriminative). On its worker, a task loads its batch from the dataset (the same path on every machine, as
for ``mcloc-gen``), masks the truth down to its search's conditioning and hands both to that worker's plugin
host of its kind (:mod:`benchmark.hosts`: one process per kind, worker and run, which loads the plugin once
and never sees the truth; closed on every worker when the run ends, and by the worker itself once idle for
:data:`HOST_IDLE_S`, for a run whose calling process died without ending it). The calling process validates and
scores every output against the truth, logs it to ``partial.jsonl`` and writes the results, exactly as a local
run does: the batch plan, the hosts' one thread each and the scoring are the same, so results.json is the
same but for its timing.

A task whose worker dies is rerun elsewhere by the scheduler; outputs are scored once, by batch, so nothing
is counted twice; an interrupted run resumes from its partial log like a local one.
"""

from __future__ import annotations

import signal
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from mcloc.dask_client import connect_scheduler
from mcloc.errors import McLocError
from mcloc.signals import stops_handled

from .api import LocalizerError
from .episodes import EpisodeSource
from .hosts import Host, Result, Role, describe_in_host
from .messages import Received
from .pipeline import Job, Scorer
from .plugins import BenchError, PluginSpec, default_workers, described_elsewhere
from .registry import absolute
from .results import ModelInfo
from .sandbox import Sandbox, SandboxError
from .search import SearchInput, SearchPlan, masked, search_scores_of

# a run of which no task has used this worker's hosts for this long has its hosts here closed: a run ends by
# releasing its hosts, so an idle one's calling process is gone (killed, or its machine lost) or stalled; a later
# task would start them anew
HOST_IDLE_S = 600.0
_lock = threading.Lock()
_hosts: dict[tuple[Any, ...], tuple[Host, threading.Lock]] = {}
_active: dict[str, float] = {}  # per run: when one of its tasks last took or gave back a host here (monotonic)
_reaper: list[threading.Thread] = []
_sources: dict[tuple[Any, ...], Any] = {}
_ended: set[str] = set()  # the runs whose hosts this worker has closed


def _source(root: str, image_size: int, use_cache: bool, fingerprint: str) -> Any:
    """This worker's view of the dataset, opened (and its shards checked) once per process."""
    key = (root, image_size, use_cache)
    with _lock:
        src = _sources.get(key)
        if src is None:
            src = _sources[key] = EpisodeSource(root, image_size=image_size, use_cache=use_cache)
    if src.describe()["fingerprint"] != fingerprint:
        import socket

        raise LocalizerError(f"the dataset at {root} on Dask worker {socket.gethostname()} is not the one the run "
                             f"scores (fingerprint {src.describe()['fingerprint']}, expected {fingerprint})")
    return src


def _host(spec: PluginSpec, role: Role, run_id: str) -> tuple[Host, threading.Lock]:
    """This worker's host of ``role`` for the run (started on first use) and its lock."""
    key = (spec.model, repr(sorted(spec.config.items())), spec.device, spec.checkpoint, role, run_id)
    with _lock:
        if run_id in _ended:
            raise LocalizerError("the run has ended")  # batch_task answers for it
        got = _hosts.get(key)
        if got is None or got[0].proc.poll() is not None:
            host = Host(spec, role)
            host.ready()
            got = _hosts[key] = (host, threading.Lock())
        _active[run_id] = time.monotonic()
        if not _reaper:
            _reaper.append(threading.Thread(target=_close_idle_hosts, name="mcloc-idle-hosts", daemon=True))
            _reaper[0].start()
    return got


def _given_back(run_id: str) -> None:
    with _lock:
        if run_id in _active:
            _active[run_id] = time.monotonic()


def _close_idle_hosts() -> None:
    """On a worker, for as long as it runs: kill the hosts of each run that no task has used here for
    :data:`HOST_IDLE_S` (one still at work, however long, keeps its run's hosts: the run is alive)."""
    while True:
        time.sleep(min(max(HOST_IDLE_S / 10, 0.05), 1.0))
        now, idle = time.monotonic(), []
        with _lock:
            for run_id, last in list(_active.items()):
                if now - last <= HOST_IDLE_S:
                    continue
                keys = [k for k in _hosts if k[-1] == run_id]
                locks = [_hosts[k][1] for k in keys]
                free = [lk for lk in locks if lk.acquire(blocking=False)]
                if len(free) < len(locks):
                    for lk in free:
                        lk.release()
                    continue
                del _active[run_id]
                idle += [_hosts.pop(k) for k in keys]
        for host, busy in idle:
            host.kill()
            busy.release()


def batch_task(spec: PluginSpec, role: Role, data: tuple[str, int, bool, str], part: list[Any], n: int,
               run_id: str) -> Result:
    """One batch's work of ``role.work`` on this worker (runs in the Dask worker), in the host of its kind that
    this worker keeps for the run ``run_id``."""
    if run_id in _ended:
        return _ended_result(n, role)
    src = _source(*data)
    batch = src.batch(part)
    inp = None if role.work == "localize" else SearchInput(masked(src.poses(part)[:, -1], role.work))
    try:
        host, lock = _host(spec, role, run_id)
        try:
            with lock:
                host.submit(n, batch, inp)
                return host.recv()
        finally:
            _given_back(run_id)
    except LocalizerError as e:
        if run_id in _ended:  # the run ended meanwhile and killed the host: nobody waits for this answer
            return _ended_result(n, role)
        return Result(n, role.work, error=e)  # an answer, not a raise: the worker would log a traceback


def _ended_result(n: int, role: Role) -> Result:
    """A task of a run that has ended: an answer no one reads, rather than an error the worker would log."""
    return Result(n, role.work, error=LocalizerError("the run has ended"))


def release_hosts(run_id: str) -> int:
    """Close this worker's hosts of the run ``run_id`` (run on every worker as the run ends, however it ends, so
    that no plugin stays loaded, on a GPU or in memory, on a cluster shared with other work); how many."""
    with _lock:
        _ended.add(run_id)  # a task of the run that starts later gets no new host
        keys = [k for k in _hosts if k[-1] == run_id]
        mine = [_hosts.pop(k)[0] for k in keys]
        _active.pop(run_id, None)
    for h in mine:
        # killed, not asked to stop: a host still busy with a cancelled task would finish it first, and its
        # pipes are that task's to close (batch_task sees the run ended)
        h.kill()
    return len(mine)


def describe_task(spec: PluginSpec, sandbox: Sandbox | None = None) -> ModelInfo | McLocError:
    """On a worker: build the plugin of ``spec`` in a host of its own (so that neither its memory nor a GPU
    context stays in the worker), and say what the run records of it. A user's error (no GPU there, a bad
    checkpoint) is returned, not raised: a raised one is logged by the worker, traceback and all, on the
    caller's terminal when the cluster is local."""
    import socket

    try:
        return describe_in_host(spec, sandbox)
    except (BenchError, LocalizerError, SandboxError) as e:
        return type(e)(f"on Dask worker {socket.gethostname()}: {e}")


def describe_on_cluster(client: Any, model: str, config: dict[str, Any] | None, device: str,
                        checkpoint: Path | str | None, sandbox: Sandbox | None = None) -> tuple[ModelInfo, PluginSpec]:
    """What the run records of the plugin, built once on one of ``client``'s workers, and the spec every worker's
    hosts build it from: its config as resolved there. A ``checkpoint`` is taken to be at the same path on every
    machine, as the dataset is, and so is a plugin file: paths relative to this process's folder."""
    target = absolute(model)
    ck = None if checkpoint is None else str(Path(checkpoint).resolve())
    info = client.submit(describe_task, PluginSpec(target, dict(config or {}), device, ck), sandbox,
                         pure=False).result()
    if isinstance(info, McLocError):
        raise info
    return described_elsewhere(info, model, checkpoint, target, device)


def connect(scheduler: str | None, workers: int | None) -> Any:
    """A client of the cluster at ``scheduler``, or of a new LocalCluster (``workers`` processes, one thread
    each; default one per core)."""
    from distributed import Client, LocalCluster  # distributed takes about a second to import: only for Dask runs

    if scheduler is None:
        # SIGINT ignored is inherited through exec, and the workers' Python then installs no KeyboardInterrupt:
        # Ctrl-C, which reaches the whole process group, stops the run here (which closes the cluster) instead
        # of printing a traceback from every worker
        with stops_handled(signal.SIG_IGN, signals=(signal.SIGINT,)):  # SIGTERM keeps its meaning for Dask
            cluster = LocalCluster(n_workers=workers or default_workers("cpu"), threads_per_worker=1,
                                   processes=True, dashboard_address=None)
        client = Client(cluster)
        client._mcloc_cluster = cluster  # closed with the client (see close)
        return client
    return connect_scheduler(scheduler, BenchError, "mcloc-bench")


def close(client: Any) -> None:
    cluster = getattr(client, "_mcloc_cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()


def execute_dask(job: Job, spec: PluginSpec, plan: SearchPlan, client: Any,
                 progress: Callable[[int, int], None] | None = None, in_flight: int | None = None,
                 sandbox: Sandbox | None = None) -> Path:
    """Run ``job`` on the cluster behind ``client`` (one thread per host, as the Dask workers have); the results'
    path."""
    from distributed import as_completed

    works = ("xy", "yaw") if job.generative else ("localize",)
    roles = {w: Role(w, replace(plan, threads=1), sandbox) for w in works}
    src = job.src
    data = (str(src.root.resolve()), src.image_size, src.use_cache, src.fingerprint)
    n_parts, total = len(job.parts), len(job.specs)
    done = len(job.log.done)
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    limit = in_flight or 2 * n_workers
    scorer = Scorer(job)
    got: dict[int, dict[str, Any]] = {}
    timing: dict[str, Any] = {"model_s": 0.0, "candidates": 0, "search_s": 0.0,
                              "processes": n_workers * len(works)}  # plugin hosts, one per worker and kind
    futures = as_completed()
    pending: set[Any] = set()
    n_next, error = 0, None
    run_id = uuid.uuid4().hex
    try:
        if progress and n_parts:
            progress(done, total)

        def submit_next() -> None:
            nonlocal n_next
            part = job.parts[n_next]
            got[n_next] = {}
            for w in works:
                f = client.submit(batch_task, spec, roles[w], data, part, n_next, run_id, pure=False,
                                  key=f"mcloc-{w}-{n_next}-{run_id}")
                pending.add(f)
                futures.add(f)
            n_next += 1

        while n_next < min(n_parts, limit):
            submit_next()
        for fut in futures:
            try:
                r: Result = fut.result()
            except Exception as e:  # noqa: BLE001 - e.g. KilledWorker: the task's workers kept dying
                raise LocalizerError(f"a Dask task of the run failed: {type(e).__name__}: {e}; the episodes scored "
                                     "before are kept: rerun the same command to resume") from None
            pending.discard(fut)
            fut.release()
            for k in ("model_s", "candidates", "search_s"):
                timing[k] += getattr(r, k)
            if r.error is not None:
                error = error or r.error  # nothing more is submitted; what is in flight is still scored
                continue
            parts = got[r.n]
            parts[r.work] = r.out
            if len(parts) < len(works):
                continue
            del got[r.n]
            out = search_scores_of(plan.mode, parts["xy"], parts["yaw"]) if job.generative else parts["localize"]
            scorer.score(Received(r.n, out))
            done += len(job.parts[r.n])
            if progress:
                progress(min(done, total), total)
            if n_next < n_parts and error is None:
                submit_next()
        if error is not None:
            raise error
        per_context = scorer.per_context()
    finally:
        scorer.close()
        try:
            if pending:
                client.cancel(list(pending))  # what is still queued or running (the run failed or was interrupted)
            client.run(release_hosts, run_id)
        except Exception:  # noqa: BLE001 - a cluster gone: its workers, and their hosts, went with it
            pass
    return job.finish(job, per_context, scorer.figure_maps, timing)
