"""The harness's pipeline: the batch plan, and the two sides of a run.

The plugin runs in the calling process's own thread, one call at a time, and nothing else of the harness
runs in that process while it works. A worker process (forked; a thread where ``fork`` is missing) does
everything else: it loads batches ahead (in a thread of its own), answers each generative search's request
for its conditioning, validates and scores the outputs against the truth, which only it loads, appends them
to ``partial.jsonl``, aggregates each context size as soon as its last episode is scored, and writes the
results. Batches and outputs cross in a shared memory map; the pipe carries only small messages.

Why a process: a numpy plugin releases and retakes the interpreter lock around each array operation, and
a harness thread beside it makes it wait at each of them. Measured with ``perf/bench.py`` and
docs/performance.md: a loading thread beside ``context_prior`` doubled its time, a loading process
barely changed it.
"""

from __future__ import annotations

import mmap
import multiprocessing as mp
import pickle
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from queue import Empty, Queue
from typing import Any

import numpy as np

from mcloc.memory import keep_freed_memory, release_free_memory
from mcloc.signals import ignore_stops

from . import messages as m
from .api import LocalizerError
from .belief import SHAPES, PoseBelief
from .calls import Caller, validate
from .episodes import POSITION_SCALE, EpisodeBatch, EpisodeSource, EpisodeSpec, owned_read_only
from .hosts import LocalizeHosts, SearchHosts
from .metrics import aggregate, score_batch
from .plugins import PluginSpec
from .results import PartialLog, RunHeader
from .sandbox import Sandbox
from .search import SearchInput, SearchPlan, SearchScores, masked

AHEAD = 2      # batches loaded ahead of the plugin
_ALIGN = 64

SLACK_BYTES = 1 << 16  # room for what a plugin adds to its output beyond the maps


def batch_plan(specs: list[EpisodeSpec], batch_size: int) -> list[list[EpisodeSpec]]:
    """The episodes in batches of up to ``batch_size``, each of one context size in protocol order, the context
    sizes' batches interleaved in proportion: the i-th of a context size's n batches goes at (i + 1/2) / n of
    the run (ties in the order of ``specs``' context sizes). A larger k costs more per episode, so in k order the
    progress bar's rate, and its ETA, would be the first k's for a third of the run; interleaved, they are the
    whole run's from its first batches, and a run stopped part-way has scored the first scenes of every k."""
    per_k: list[list[list[EpisodeSpec]]] = []
    for k in dict.fromkeys(s.k for s in specs):
        ks = [s for s in specs if s.k == k]
        per_k.append([ks[i:i + batch_size] for i in range(0, len(ks), batch_size)])
    slots = sorted((Fraction(2 * i + 1, 2 * len(parts)), j, i) for j, parts in enumerate(per_k) for i in range(len(parts)))
    return [per_k[j][i] for _, j, i in slots]


@dataclass
class Job:
    """Everything the worker needs for a run. The calling process gives it away before the plugin runs
    (:meth:`take`): none of it, the truth included, is left in a frame that calls the plugin."""

    name: str
    src: EpisodeSource
    header: RunHeader
    log: PartialLog                 # open, resumed: the worker appends to it and closes it
    specs: list[EpisodeSpec]
    parts: list[list[EpisodeSpec]]
    figure_specs: list[EpisodeSpec]
    generative: bool
    finish: Callable[..., Path]     # (job, per_context, figure_maps, plugin timing) -> results path
    results_path: Path
    todo: int                       # episodes scored in this run
    t_start: float

    def take(self) -> Job:
        """A copy holding everything; this object is emptied."""
        out = Job(**vars(self))
        for k in vars(self):
            setattr(self, k, None)
        return out


class _Slots:
    """``n`` regions of ``size`` bytes in one anonymous shared memory map (inherited by a forked worker)."""

    def __init__(self, n: int, size: int):
        self.n, self.size = n, _aligned(size)
        self.mem = mmap.mmap(-1, self.n * self.size)

    def views(self, slot: int, shapes: list[tuple[np.dtype, tuple[int, ...]]]
              ) -> tuple[list[np.ndarray], list[tuple[int, str, tuple[int, ...]]]]:
        """Writable arrays of the given dtypes and shapes laid out one after another in ``slot``, and their
        (offset, dtype, shape) for :meth:`get_arrays`."""
        off, arrays, meta = slot * self.size, [], []
        for dt, shape in shapes:
            count = int(np.prod(shape))
            if off + count * dt.itemsize > (slot + 1) * self.size:
                raise ValueError("arrays larger than a slot")
            arrays.append(np.frombuffer(self.mem, dt, count, off).reshape(shape))
            meta.append((off, dt.str, shape))
            off += _aligned(count * dt.itemsize)
        return arrays, meta

    def get_arrays(self, meta: list[tuple[int, str, tuple[int, ...]]]) -> list[np.ndarray]:
        """Fresh arrays (owning their data) copied out of the slot."""
        return [np.frombuffer(self.mem, np.dtype(dt), int(np.prod(shape)), off).reshape(shape).copy()
                for off, dt, shape in meta]

    def put_object(self, slot: int, obj: Any) -> tuple[Any, ...]:
        """``obj`` pickled, its array buffers in ``slot`` (in the message itself when they do not fit)."""
        bufs: list[pickle.PickleBuffer] = []
        head = pickle.dumps(obj, protocol=5, buffer_callback=bufs.append)
        raws = [b.raw() for b in bufs]
        if sum(_aligned(r.nbytes) for r in raws) > self.size:
            return ("inline", pickle.dumps(obj, protocol=5))
        off, spans = slot * self.size, []
        for r in raws:
            self.mem[off:off + r.nbytes] = r
            spans.append((off, r.nbytes))
            off += _aligned(r.nbytes)
        return ("slot", head, spans)

    def get_object(self, msg: tuple[Any, ...]) -> Any:
        if msg[0] == "inline":
            return pickle.loads(msg[1])
        _, head, spans = msg
        with memoryview(self.mem) as view:
            bufs = [bytearray(view[o:o + n]) for o, n in spans]  # one copy each (a slice of the map is a copy)
        return pickle.loads(head, buffers=bufs)


def _aligned(n: int) -> int:
    return -(-n // _ALIGN) * _ALIGN


def _batch_bytes(job: Job) -> int:
    """The largest batch of the run, in bytes, as :meth:`_Slots.views` lays it out."""
    if not job.parts:
        return _ALIGN
    s = job.src.image_size
    b = max(len(p) for p in job.parts)
    k = max(p[0].k for p in job.parts)
    return sum(_aligned(n) for n in (b * k * 3 * s * s * 4, b * k * 5 * 8, b * 3 * s * s * 4))


def _output_bytes(job: Job) -> int:
    """Room for one output: every map of a batch in float64, twice over (a plugin may add its own fields)."""
    b = max((len(p) for p in job.parts), default=1)
    cells = sum(int(np.prod(s)) for s in SHAPES.values())   # xy 100 x 100, z, yaw, pitch
    return 2 * b * 8 * cells + SLACK_BYTES


@dataclass(frozen=True)
class HostPlan:
    """A run whose plugin works in hosts (:mod:`benchmark.hosts`): how to build the plugin, its search plan, and
    for a generative one ``n_xy`` x, y search processes beside the yaw search's (each with the plan's threads);
    a discriminative one (sandboxed) has one host; ``sandbox``: what the hosts run in."""

    spec: PluginSpec
    plan: SearchPlan
    n_xy: int
    generative: bool = True
    sandbox: Sandbox | None = None

    def start(self) -> SearchHosts | LocalizeHosts:
        if self.generative:
            return SearchHosts(self.spec, self.plan, self.n_xy, self.sandbox)
        return LocalizeHosts(self.spec, self.plan, self.sandbox)


def execute(caller: Caller | HostPlan, job: Job, progress: Callable[[int, int], None] | None = None) -> Path:
    """Run the plugin over ``job`` (given away to the worker): in this thread through ``caller``, or, for a
    generative plugin, in the search hosts of a :class:`HostPlan`; the results' path."""
    keep_freed_memory()  # before the fork: both processes keep their freed temporaries (mcloc/memory.py)
    n_parts, total, done = len(job.parts), len(job.specs), len(job.log.done)
    sizes = [len(p) for p in job.parts]
    batches, outputs = _Slots(AHEAD, _batch_bytes(job)), _Slots(2, _output_bytes(job))
    here, there = mp.Pipe()
    release_free_memory()  # so that the pages the plugin reuses are not copied on write after the fork
    worker = _start(here, there, job.take(), batches, outputs)
    side = _PluginSide(here, batches, outputs)
    pool = None
    try:
        if progress and n_parts:
            progress(done, total)

        def sent(n: int) -> None:
            nonlocal done
            done += sizes[n]
            if progress:
                progress(min(done, total), total)

        if isinstance(caller, HostPlan):
            pool = caller.start()
            timing = _hosted(side, pool, n_parts, caller.spec.model, sent)
        else:
            for n in range(n_parts):
                batch = side.batch(n)
                out = caller.output(batch, side.conditioning(n, None), lambda i, n=n: side.conditioning(n, i))
                keys = batch.keys
                del batch
                side.send_output(n, out, caller.loc.name, keys)
                sent(n)
            timing = {"model_s": caller.model_seconds, "candidates": caller.stats.candidates,
                      "search_s": caller.stats.seconds}
        side.send(m.End(timing))
        return side.wait_done().path
    except BaseException:
        side.stop()
        raise
    finally:
        if pool is not None:
            pool.close()
        worker.join(timeout=60)
        if worker.is_alive() and hasattr(worker, "kill"):
            worker.kill()  # not terminate(): the worker ignores SIGTERM (above)
        here.close()


def _hosted(side: _PluginSide, pool: SearchHosts | LocalizeHosts, n_parts: int, name: str,
            sent: Callable[[int], None]) -> dict[str, Any]:
    """Keep every host busy (two batches queued per x, y search host, or for the one localize host), sending each
    batch's maps to the worker as its searches finish; the hosts' timing."""
    keys: dict[int, tuple[str, ...]] = {}
    n_next = 0
    while n_next < n_parts or pool.in_flight:
        while n_next < n_parts and pool.in_flight < pool.capacity:
            batch = side.batch(n_next)
            keys[n_next] = batch.keys
            pool.submit(n_next, batch, side.conditioning(n_next, None) if pool.needs_conditioning else None)
            del batch
            n_next += 1
        for n, out in pool.collect():
            side.send_output(n, out, name, keys.pop(n))
            sent(n)
    return dict(pool.timing)


def _start(ours: Any, conn: Any, job: Job, batches: _Slots, outputs: _Slots) -> Any:
    """The worker, forked (its memory is a copy: nothing is pickled), or a thread where fork is missing."""
    if "fork" in mp.get_all_start_methods():
        # a forked Process's arguments are not pickled: the child has its own copy of ``handoff``; the parent's
        # is emptied at once, so that nothing of the job stays reachable from the plugin's frames
        handoff = [conn, job, batches, outputs, ours]
        p = mp.get_context("fork").Process(target=_worker_main, args=(handoff,), name="mcloc-harness", daemon=True)
        p.start()
        handoff.clear()
        conn.close()
        return p
    t = threading.Thread(target=_worker_main, args=([conn, job, batches, outputs, None],), name="mcloc-harness",
                         daemon=True)
    t.start()
    return t


def one_blas_thread() -> None:
    """Keep this process's BLAS (and OpenMP) to one thread. In the forked worker: its only BLAS call, the
    bootstrap's matrix product, would otherwise wake a pool of BLAS threads that spin on after the call,
    on the cores the plugin computes on (docs/performance.md). Not in the thread fallback: the limit is
    per process, and the plugin's is its own."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


class _PluginSide:
    """The calling process's end of the pipe: batches, conditioning and output slots."""

    def __init__(self, conn: Any, batches: _Slots, outputs: _Slots):
        self.conn, self.batches, self.outputs = conn, batches, outputs
        self.batches_ready: dict[int, m.BatchReady] = {}
        self.answers: deque[m.Conditioning] = deque()
        self.done: m.Done | None = None
        self.free_outputs = list(range(outputs.n))
        self.stopped = False

    def _next(self) -> Any:
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            raise LocalizerError("the benchmark's worker process stopped unexpectedly") from None
        if isinstance(msg, m.Failed):
            self.stopped = True
            raise msg.error
        return msg

    def send(self, msg: Any) -> None:
        """Send ``msg``; if the worker has ended, raise the error it left (or say that it is gone)."""
        try:
            self.conn.send(msg)
        except OSError:
            while True:
                self._next()  # raises the worker's error, or says that it stopped

    def _take_one(self) -> None:
        msg = self._next()
        if isinstance(msg, m.FreeOutput):
            self.free_outputs.append(msg.slot)
        elif isinstance(msg, m.BatchReady):
            self.batches_ready[msg.n] = msg
        elif isinstance(msg, m.Conditioning):
            self.answers.append(msg)
        elif isinstance(msg, m.Done):
            self.done = msg
        else:
            raise LocalizerError(f"the benchmark's worker sent an unexpected {type(msg).__name__}")

    def wait_done(self) -> m.Done:
        while self.done is None:
            self._take_one()
        return self.done

    def batch(self, n: int) -> EpisodeBatch:
        while n not in self.batches_ready:
            self._take_one()
        ready = self.batches_ready.pop(n)
        ci, cp, ti = (owned_read_only(a) for a in self.batches.get_arrays(ready.meta))
        self.send(m.FreeBatch(ready.slot))
        return EpisodeBatch(ci, cp, ti, ready.keys)

    def conditioning(self, n: int, i: int | None) -> Callable[[str], SearchInput]:
        def cond(which: str) -> SearchInput:
            self.send(m.AskConditioning(n, which, i))
            while not self.answers:
                self._take_one()
            return self.answers.popleft().inp
        return cond

    def send_output(self, n: int, out: Any, name: str, keys: tuple[str, ...]) -> None:
        if not isinstance(out, PoseBelief | SearchScores):
            validate(name, out, keys)  # raises, naming what came back (it might not pickle)
        while not self.free_outputs:
            self._take_one()  # until the worker has copied an earlier output out of its slot
        slot = self.free_outputs.pop()
        self.send(m.Output(n, slot, self.outputs.put_object(slot, out)))

    def stop(self) -> None:
        """After a failure here: the worker scores what it was given, keeps it, and ends."""
        if self.stopped:
            return
        try:
            self.conn.send(m.Stop())
            while not isinstance(self._next(), m.Done):
                pass
        except BaseException:  # noqa: BLE001 - the failure being raised already says what went wrong
            pass


def _worker_main(handoff: list[Any]) -> None:
    """The worker's body; ``handoff``: the pipe's end, the job, the two slot maps and (forked) the copy of the
    plugin side's end of the pipe, which it closes (None in a thread)."""
    conn, job, batches, outputs, theirs = handoff
    handoff.clear()
    if theirs is not None:
        theirs.close()  # the forked copy of the plugin side's end: so that its death reads as EOF here
        one_blas_thread()
        # a stop sent to the whole process group (Ctrl-C, Slurm's SIGTERM): the plugin's side handles it and
        # sends Stop, and this process then scores and logs every output it was given before it ends (a
        # KeyboardInterrupt here would drop them)
        ignore_stops()
    try:
        path = _Worker(conn, job, batches, outputs).serve()
        conn.send(m.Done(path))
    except BaseException as e:  # noqa: BLE001 - handed to the plugin's side, which raises it
        for err in (e, LocalizerError(f"{type(e).__name__}: {e}")):  # the second where the first does not pickle
            try:
                conn.send(m.Failed(err))
                break
            except Exception:  # noqa: BLE001 - the plugin's side is gone, or the error does not pickle
                continue
    finally:
        conn.close()


class _Worker:
    """Scores, logs and finishes the run in its main thread; a loader thread fills the free batch slots in
    order, and a receiving thread answers the plugin side at once (a search's conditioning, an output copied
    out of its slot) so that it never waits for a batch being scored."""

    def __init__(self, conn: Any, job: Job, batches: _Slots, outputs: _Slots):
        self.conn, self.job, self.batches, self.outputs = conn, job, batches, outputs
        self.src = job.src
        self.scorer = Scorer(job)
        self.truths: dict[int, np.ndarray] = {}
        self.inbox: Queue = Queue()
        self.free_slots: Queue = Queue()
        for slot in range(batches.n):
            self.free_slots.put(slot)
        self.sending = threading.Lock()

    def _send(self, msg: Any) -> None:
        with self.sending:
            self.conn.send(msg)

    def _receive(self) -> None:
        """The plugin side's messages: conditioning answered here, the rest queued for the main thread."""
        try:
            while True:
                msg = self.conn.recv()
                if isinstance(msg, m.AskConditioning):
                    self._answer(msg)
                    continue
                if isinstance(msg, m.Output):
                    out = self.outputs.get_object(msg.body)
                    self._send(m.FreeOutput(msg.slot))
                    self.truths.pop(msg.n, None)
                    msg = m.Received(msg.n, out)
                self.inbox.put(msg)
                if isinstance(msg, m.End | m.Stop):
                    return
        except BaseException as e:  # noqa: BLE001 - the plugin's side is gone (EOF) or sent garbage
            self.inbox.put(m.Gone(e))

    def serve(self) -> Path | None:
        pending, timing = deque(), None  # type: ignore[var-annotated]
        threading.Thread(target=self._receive, name="mcloc-receive", daemon=True).start()
        loader = threading.Thread(target=self._loader, name="mcloc-load", daemon=True)
        loader.start()
        try:
            while True:
                try:
                    msg = self.inbox.get_nowait()
                except Empty:
                    msg = None
                if msg is None:
                    if pending:
                        self.scorer.score(pending.popleft())
                        continue
                    if timing is not None:
                        break
                    msg = self.inbox.get()
                if isinstance(msg, m.FreeBatch):
                    self.free_slots.put(msg.slot)
                elif isinstance(msg, m.Received):
                    pending.append(msg)
                elif isinstance(msg, m.End):
                    timing = msg.timing
                elif isinstance(msg, m.Stop):
                    while pending:
                        self.scorer.score(pending.popleft())  # keep what the plugin did before it failed
                    return None
                elif isinstance(msg, m.Gone):
                    raise msg.error
                else:
                    raise LocalizerError(f"the plugin side sent an unexpected {type(msg).__name__}")
            per_context = self.scorer.per_context()
        finally:
            self.free_slots.put(None)  # the loader ends (it has loaded everything, or the run failed)
            loader.join()
            self.scorer.close()
        return self.job.finish(self.job, per_context, self.scorer.figure_maps, timing)

    def _loader(self) -> None:
        """Loads the batches in order into the free batch slots, beside the scoring (the copies and the
        conversion run outside the interpreter lock, so the two overlap on a second core)."""
        try:
            for n in range(len(self.job.parts)):
                slot = self.free_slots.get()
                if slot is None:
                    return
                self._load(n, slot)
        except BaseException as e:  # noqa: BLE001 - the main thread raises it
            self.inbox.put(m.Gone(e))

    def _load(self, n: int, slot: int) -> None:
        part = self.job.parts[n]
        arrays, meta = self.batches.views(slot, self.src.batch_shapes(part))
        batch = self.src.batch(part, out=arrays)  # straight into the slot
        del arrays
        if self.job.generative:
            self.truths[n] = self.src.poses(part)[:, -1]
        self._send(m.BatchReady(n, slot, meta, batch.keys))

    def _answer(self, ask: m.AskConditioning) -> None:
        truth = self.truths[ask.n] if ask.i is None else self.truths[ask.n][ask.i:ask.i + 1]
        self._send(m.Conditioning(SearchInput(masked(truth, ask.which))))



class Scorer:
    """Validates and scores each batch's output against the truth, appends the records to the run's partial
    log, keeps the figure episodes' maps, and aggregates each context size once its last episode is scored."""

    def __init__(self, job: Job):
        self.job, self.src, self.log = job, job.src, job.log
        self.figure_keys = {s.key() for s in job.figure_specs}
        self.figure_maps: dict[str, PoseBelief] = {}
        self.left = {k: sum(1 for s in job.specs if s.k == k and s.key() not in self.log.done)
                     for k in dict.fromkeys(s.k for s in job.specs)}
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="mcloc-aggregate")
        self.aggregates: dict[int, Future] = {k: self._aggregate(k) for k, n in self.left.items() if n == 0}

    def _aggregate(self, k: int) -> Future:
        recs = [self.log.done[s.key()] for s in self.job.specs if s.k == k]
        return self.pool.submit(aggregate, recs)

    def score(self, received: m.Received) -> None:
        """Score a batch's output (episodes already in the log are not scored again)."""
        n, out = received.n, received.out
        part = self.job.parts[n]
        keys = tuple(s.key() for s in part)
        belief = validate(self.job.name, out, keys)
        poses = self.src.poses(part)
        for i, key in enumerate(keys):
            if key in self.figure_keys:
                self.figure_maps[key] = belief.select(i)
        new = [i for i, key in enumerate(keys) if key not in self.log.done]
        if not new:
            return  # a part re-run for its figures only
        truth, ctx = poses[:, -1], poses[:, :-1]
        scores = score_batch(belief, truth, ctx, POSITION_SCALE)
        self.log.append([{"key": part[i].key(), "k": part[i].k, "scene": part[i].scene,
                          "context": list(part[i].context), "target": part[i].target, "truth": truth[i].tolist(),
                          **scores[i]} for i in new])
        k = part[0].k
        self.left[k] -= len(new)
        if self.left[k] == 0:
            self.aggregates[k] = self._aggregate(k)

    def per_context(self) -> dict[str, Any]:
        return {str(k): f.result() for k, f in self.aggregates.items()}

    def close(self) -> None:
        self.pool.shutdown(wait=True)
        self.log.close()
