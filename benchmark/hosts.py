"""Plugin hosts: processes that each build their own instance of a plugin and do one kind of its work.

A generative run's searches are scored in hosts, one kind per process: x, y search hosts and a yaw search
host. The x, y search's candidates carry the true yaw and the yaw search's the true x, y; a host only ever
sees its own kind's conditioning, so a plugin that remembers what one search showed it (on its instance or in
a module) gains nothing in the other. Each host loads the model once and gets batches, and its search's
conditioning, by message; it never sees the truth. The same hosts serve the Dask backend, one set per Dask
worker (:mod:`benchmark.dask_backend`).

A host is a fresh interpreter (``python -m benchmark.hosts``, so it works from daemonic Dask workers too)
with ``threads`` BLAS/OpenMP threads; it talks over two pipes given to it by number, and keeps the parent's
stdout and stderr for the plugin's own output. A reader thread takes the next task while the plugin computes,
so that a parent sending work never waits for a busy host.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection, wait
from pathlib import Path
from queue import Queue
from typing import Any

import numpy as np

from mcloc.signals import ignore_stops

from .api import LocalizerError
from .calls import Caller
from .episodes import EpisodeBatch, owned_read_only
from .plugins import PluginSpec, build, describe
from .registry import absolute
from .results import ModelInfo
from .sandbox import Sandbox, launch, plugin_paths, remove_cgroup
from .search import SearchInput, SearchPlan, search_scores_of

WORKS = ("xy", "yaw", "localize", "describe")  # describe: build the plugin, say what it is, end
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class Role:
    """What a host does: ``work`` (a search kind, ``"xy"`` or ``"yaw"``, ``"localize"``, or ``"describe"``), with the
    run's :class:`~benchmark.search.SearchPlan` (its mode, chunk, call timeout and the host's thread count; 0:
    the libraries' own default), and the :class:`~benchmark.sandbox.Sandbox` it runs in (None: none)."""

    work: str
    plan: SearchPlan = SearchPlan()
    sandbox: Sandbox | None = None


@dataclass
class Result:
    """A task's answer: its output (a search's return value, or a belief) or the plugin's error, and the
    plugin's seconds and candidates spent on it."""

    n: int
    work: str
    out: Any = None
    error: BaseException | None = None
    model_s: float = 0.0
    candidates: int = 0
    search_s: float = 0.0


class Host:
    """One host process; :meth:`submit` queues a task, :meth:`recv` returns the next :class:`Result` in order."""

    def __init__(self, spec: PluginSpec, role: Role):
        if role.work not in WORKS:
            raise ValueError(f"host work must be one of {WORKS}, got {role.work!r}")
        self.spec, self.role = spec, role
        self.cgroup: Path | None = None
        r_task, w_task = os.pipe()
        r_res, w_res = os.pipe()
        threads = {v: str(role.plan.threads) for v in THREAD_VARS} if role.plan.threads else {}
        path = os.pathsep.join(p for p in sys.path if p)  # resolves plugins as this process does
        cmd = [sys.executable, "-m", "benchmark.hosts", str(r_task), str(w_res)]
        try:
            if role.sandbox is None:
                env = dict(os.environ, PYTHONPATH=path, **threads)
                self.proc = subprocess.Popen(cmd, pass_fds=(r_task, w_res), env=env, stdin=subprocess.DEVNULL)
            else:
                # the sandbox has its own working folder: the plugin's file and checkpoint by absolute path
                ck = None if spec.checkpoint is None else str(Path(spec.checkpoint).resolve())
                spec = replace(spec, model=absolute(spec.model), checkpoint=ck)
                go = launch(role.sandbox, cmd, plugin_paths(spec.model, spec.checkpoint),
                            {"PYTHONPATH": path, **threads}, spec.device)
                self.cgroup = go.cgroup
                self.proc = subprocess.Popen(go.argv, pass_fds=(r_task, w_res), env=go.env, preexec_fn=go.preexec,
                                             stdin=subprocess.DEVNULL)
        except BaseException:
            for fd in (r_task, w_task, r_res, w_res):
                os.close(fd)
            remove_cgroup(self.cgroup)
            raise
        os.close(r_task)
        os.close(w_res)
        self.tx = Connection(w_task, readable=False)
        self.rx = Connection(r_res, writable=False)
        self.pending = 0
        self.tx.send((spec, role))

    def submit(self, n: int, batch: EpisodeBatch, inp: SearchInput | None = None) -> None:
        arrays = (np.asarray(batch.context_images), np.asarray(batch.context_poses), np.asarray(batch.target_images))
        try:
            self.tx.send(("task", n, arrays, batch.keys, None if inp is None else np.asarray(inp.cond)))
        except OSError:
            self._gone()
        self.pending += 1

    def _gone(self, when: str = "unexpectedly") -> None:
        code = self.proc.wait()
        raise LocalizerError(f"the benchmark's {self.role.work} process for {self.spec.model!r} stopped "
                             f"{when} (exit code {code})") from None

    def recv(self) -> Result:
        """The next result; a host that died is an error saying so."""
        try:
            msg = self.rx.recv()
        except (EOFError, OSError):
            self._gone()
        if not isinstance(msg, Result):
            raise LocalizerError(f"a benchmark host sent an unexpected {type(msg).__name__}")
        self.pending -= 1
        return msg

    def ready(self) -> ModelInfo | None:
        """Wait until the host has built its plugin (raising the error if it could not); for a ``describe`` host,
        what the run records of that instance (:func:`benchmark.plugins.describe`)."""
        msg = self._recv_raw()
        if isinstance(msg, tuple) and len(msg) == 2 and msg[0] == "ready" and isinstance(msg[1], ModelInfo | None):
            return msg[1]
        if isinstance(msg, tuple) and msg and msg[0] == "failed":
            raise msg[1]
        raise LocalizerError(f"a benchmark host sent {msg!r} instead of ready")

    def _recv_raw(self) -> Any:
        try:
            return self.rx.recv()
        except (EOFError, OSError):
            self._gone("before it was ready")

    def stop(self) -> None:
        """Ask the host to end after its current task (see :func:`close_hosts`)."""
        try:
            self.tx.send(("stop",))
        except OSError:
            pass
        for c in (self.tx, self.rx):
            c.close()

    def close(self) -> None:
        close_hosts([self])

    def kill(self) -> None:
        """End the host at once (a sandboxed one with all it started), and remove its cgroup."""
        self.proc.kill()
        self.proc.wait()
        remove_cgroup(self.cgroup)


def close_hosts(hosts: list[Host], grace_s: float = 5.0) -> None:
    """Stop every host, give them ``grace_s`` seconds together to finish their current call, then kill the rest."""
    import time

    for h in hosts:
        h.stop()
    deadline = time.monotonic() + grace_s
    for h in hosts:
        try:
            h.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            h.proc.kill()
            h.proc.wait()
        remove_cgroup(h.cgroup)


def start_hosts(spec: PluginSpec, roles: list[Role]) -> list[Host]:
    """Hosts for ``roles``, started together and ready (all closed again if one fails)."""
    hosts: list[Host] = []
    try:
        for r in roles:
            hosts.append(Host(spec, r))
        for h in hosts:
            h.ready()
    except BaseException:
        close_hosts(hosts)
        raise
    return hosts


def wait_any(hosts: list[Host]) -> list[Host]:
    """The hosts with a result ready (waits for at least one of those with pending tasks)."""
    busy = {h.rx: h for h in hosts if h.pending}
    return [busy[c] for c in wait(list(busy))]  # type: ignore[index]


# --- inside a host ---------------------------------------------------------------------------------------------


def _batch(arrays: tuple[np.ndarray, ...], keys: tuple[str, ...]) -> EpisodeBatch:
    ci, cp, ti = (owned_read_only(np.array(a)) for a in arrays)
    return EpisodeBatch(ci, cp, ti, tuple(keys))


def _serve(rx: Connection, tx: Connection) -> None:
    spec, role = rx.recv()
    try:
        loc = build(spec)
        info = describe(spec.model, loc) if role.work == "describe" else None  # hashes the checkpoint: only here
    except BaseException as e:  # noqa: BLE001 - handed to the parent, which raises it
        if not isinstance(e, Exception):  # SystemExit, KeyboardInterrupt: the parent must not end as the plugin asks
            e = LocalizerError(f"model {spec.model!r} raised {type(e).__name__}({e}) while it was imported or built: a "
                               "plugin must not exit or interrupt the run")
        tx.send(("failed", _picklable(e)))
        return
    tx.send(("ready", info))
    if info is not None:
        return
    caller = Caller(loc, role.plan)
    tasks: Queue = Queue()

    def reader() -> None:
        try:
            while True:
                msg = rx.recv()
                tasks.put(msg)
                if msg[0] == "stop":
                    return
        except (EOFError, OSError):
            # the pipe closed with no stop: the parent is gone (killed, or its Dask worker died), and no one
            # will read this call's answer, which for a generative search can be minutes of both cores away
            os._exit(0)

    threading.Thread(target=reader, name="mcloc-host-read", daemon=True).start()
    while True:
        msg = tasks.get()
        if msg[0] == "stop":
            return
        _, n, arrays, keys, cond = msg
        batch = _batch(arrays, keys)
        before = (caller.model_seconds, caller.stats.candidates, caller.stats.seconds)
        res = Result(n, role.work)
        try:
            if role.work == "localize":
                res.out = caller.output(batch)
            else:
                cond = owned_read_only(np.array(cond, dtype=np.float64))
                res.out = caller.one_search(role.work, batch, SearchInput(cond))
        except BaseException as e:  # noqa: BLE001 - the parent raises it
            res.error = _picklable(e)
        res.model_s = caller.model_seconds - before[0]
        res.candidates = caller.stats.candidates - before[1]
        res.search_s = caller.stats.seconds - before[2]
        del batch, cond
        try:
            tx.send(res)
        except OSError:  # the run ended (it failed elsewhere, or was interrupted): nothing is waiting
            return


def _picklable(e: BaseException) -> BaseException:
    import pickle

    try:
        pickle.dumps(e)
        return e
    except Exception:  # noqa: BLE001 - an error that does not pickle travels as its text
        return LocalizerError(f"{type(e).__name__}: {e}")


def main(argv: list[str]) -> None:
    # a stop sent to the whole process group (Ctrl-C, Slurm's SIGTERM): the run's own process handles it (keeping
    # what was scored) and then stops the hosts, so a host does not die mid-call with a traceback of its own
    ignore_stops()
    rx = Connection(int(argv[0]), writable=False)
    tx = Connection(int(argv[1]), readable=False)
    try:
        _serve(rx, tx)
    finally:
        tx.close()
        rx.close()


def describe_in_host(spec: PluginSpec, sandbox: Sandbox | None) -> ModelInfo:
    """What a run records of the plugin of ``spec``, built in a host of its own (a sandboxed one: the calling
    process never runs the plugin's code) and closed again."""
    host = Host(spec, Role("describe", sandbox=sandbox))
    try:
        info = host.ready()
        assert info is not None  # a describe host's ready carries it
        return info
    finally:
        host.close()


class LocalizeHosts:
    """A discriminative run's plugin in a host of its own (``--sandbox``): :meth:`submit` gives it a batch,
    :meth:`collect` returns the beliefs in order. Its threads are the libraries' default, as in the calling
    process, so that its arithmetic, and its scores, are the same."""

    needs_conditioning = False

    def __init__(self, spec: PluginSpec, plan: SearchPlan, sandbox: Sandbox | None):
        self.hosts = start_hosts(spec, [Role("localize", replace(plan, threads=0), sandbox)])
        self.pending: set[int] = set()
        self.timing = {"model_s": 0.0, "candidates": 0, "search_s": 0.0, "processes": 1}

    @property
    def capacity(self) -> int:
        return 2

    def submit(self, n: int, batch: EpisodeBatch, conditioning: Any = None) -> None:
        self.hosts[0].submit(n, batch)
        self.pending.add(n)

    @property
    def in_flight(self) -> int:
        return len(self.pending)

    def collect(self) -> list[tuple[int, Any]]:
        r = self.hosts[0].recv()
        self.timing["model_s"] += r.model_s
        if r.error is not None:
            raise r.error
        self.pending.discard(r.n)
        return [(r.n, r.out)]

    def close(self) -> None:
        close_hosts(self.hosts)


class SearchHosts:
    """A generative run's hosts: ``n_xy`` x, y search hosts (batch n on host n mod ``n_xy``) and one yaw search
    host. :meth:`submit` gives a batch and its two conditionings; :meth:`collect` returns the batches whose
    two searches are both done, as :class:`SearchScores`."""

    needs_conditioning = True

    def __init__(self, spec: PluginSpec, plan: SearchPlan, n_xy: int, sandbox: Sandbox | None = None):
        self.hosts = start_hosts(spec, [*(Role("xy", plan, sandbox) for _ in range(n_xy)), Role("yaw", plan, sandbox)])
        self.xy, self.yaw = self.hosts[:n_xy], self.hosts[n_xy]
        self.mode = plan.mode
        self.parts: dict[int, dict[str, Any]] = {}
        self.timing = {"model_s": 0.0, "candidates": 0, "search_s": 0.0, "processes": len(self.hosts)}

    def submit(self, n: int, batch: EpisodeBatch, conditioning: Any) -> None:
        self.xy[n % len(self.xy)].submit(n, batch, conditioning("xy"))
        self.yaw.submit(n, batch, conditioning("yaw"))
        self.parts[n] = {}

    @property
    def in_flight(self) -> int:
        return len(self.parts)

    @property
    def capacity(self) -> int:
        """Batches kept in flight: two per x, y host."""
        return 2 * len(self.xy)

    def collect(self) -> list[tuple[int, Any]]:
        """The batches completed since the last call (waits for at least one search to finish)."""
        done = []
        for h in wait_any(self.hosts):
            r = h.recv()
            self.timing["model_s"] += r.model_s
            self.timing["candidates"] += r.candidates
            self.timing["search_s"] += r.search_s
            if r.error is not None:
                raise r.error
            got = self.parts[r.n]
            got[r.work] = r.out
            if len(got) == 2:
                del self.parts[r.n]
                done.append((r.n, search_scores_of(self.mode, got["xy"], got["yaw"])))
        return done

    def close(self) -> None:
        close_hosts(self.hosts)


if __name__ == "__main__":
    from benchmark.hosts import main as _main  # the classes a host pickles are this module's, not __main__'s

    _main(sys.argv[1:])
