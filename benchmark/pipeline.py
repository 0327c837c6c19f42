"""The harness's pipeline: the batch plan, the plugin's own thread, the loop that feeds it, and scoring.

The plugin runs in a thread of its own, one call at a time (plugins need not be thread-safe). That
thread's frames hold the plugin, the batches it is given and, during a generative search, that search's
own conditioning: nothing of the answer, and no frame index. The main thread loads batches ahead (in a
loader thread, which also builds each full search's candidates), answers each search's request with that
search's conditioning and candidates alone, and hands outputs to a scoring thread
that validates them, scores them against the truth it loads itself, appends them to ``partial.jsonl`` and
aggregates each context size as soon as its last episode is scored.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from queue import Queue
from typing import Any

import numpy as np

from .belief import PoseBelief
from .calls import Caller, validate
from .episodes import POSITION_SCALE, EpisodeSource, EpisodeSpec
from .metrics import aggregate, score_batch
from .results import PartialLog
from .search import SEARCHED, SearchInput, conditioning_of, full_candidates, masked


def batch_plan(specs: list[EpisodeSpec], batch_size: int) -> list[list[EpisodeSpec]]:
    """The episodes in batches of up to ``batch_size``, each of one context size, in protocol order."""
    parts: list[list[EpisodeSpec]] = []
    for k in dict.fromkeys(s.k for s in specs):
        ks = [s for s in specs if s.k == k]
        parts += [ks[i:i + batch_size] for i in range(0, len(ks), batch_size)]
    return parts


def _plugin_thread(caller: Caller, inbox: Queue, outbox: Queue, replies: Queue) -> None:
    """Call the plugin on each batch of ``inbox``; a search asks ``outbox`` for its conditioning and waits on
    ``replies``. Outputs and failures go to ``outbox``."""

    def ask(n: int, i: int | None) -> Callable[[str], np.ndarray]:
        def conditioning(which: str) -> np.ndarray:
            outbox.put(("cond", n, which, i))
            return replies.get()
        return conditioning

    while (item := inbox.get()) is not None:
        n, batch = item
        try:
            out = caller.output(batch, ask(n, None), lambda i, n=n: ask(n, i))
        except BaseException as e:  # noqa: BLE001 - handed to the main thread, which raises it
            outbox.put(("error", n, e))
            return
        outbox.put(("out", n, out))


def drive(caller: Caller, src: EpisodeSource, parts: list[list[EpisodeSpec]],
          on_output: Callable[[int, Any], None], ahead: int = 2) -> None:
    """Run the plugin over ``parts``; ``on_output(n, output)`` for each part in order. Raises the plugin's error."""
    if not parts:
        return
    inbox: Queue = Queue()
    outbox: Queue = Queue()
    replies: Queue = Queue()
    generative = caller.loc.kind == "generative"
    threading.Thread(target=_plugin_thread, args=(caller, inbox, outbox, replies), daemon=True,
                     name="mcloc-plugin").start()
    truths: dict[int, np.ndarray] = {}
    with ThreadPoolExecutor(1, thread_name_prefix="mcloc-load") as loader:
        def load(part: list[EpisodeSpec]) -> tuple[Any, dict[str, Any] | None]:
            if not generative:
                return src.batch(part), None
            truth = src.poses(part)[:, -1]
            prebuilt = {w: full_candidates(truth, w) for w in SEARCHED} if caller.search == "full" else {}
            return src.batch(part), {"truth": truth, "full": prebuilt}

        loads = deque(loader.submit(load, p) for p in parts[:ahead])
        fed = 0

        def feed() -> None:
            nonlocal fed
            if fed < len(parts):
                batch, truth = loads.popleft().result()
                if fed + ahead < len(parts):
                    loads.append(loader.submit(load, parts[fed + ahead]))
                if truth is not None:
                    truths[fed] = truth
                inbox.put((fed, batch))
                fed += 1

        for _ in range(ahead):
            feed()  # batches wait in the inbox: the plugin never waits for a load
        finished = 0
        try:
            while finished < len(parts):
                msg = outbox.get()
                if msg[0] == "cond":
                    _, n, which, i = msg
                    held = truths[n]
                    if i is None:  # only this search's candidates cross into the plugin thread
                        replies.put(SearchInput(masked(held["truth"], which), held["full"].get(which)))
                    else:
                        replies.put(conditioning_of(held["truth"][i:i + 1])(which))
                elif msg[0] == "out":
                    truths.pop(msg[1], None)
                    on_output(msg[1], msg[2])
                    finished += 1
                    feed()
                else:
                    raise msg[2]
        finally:
            inbox.put(None)
            for f in loads:
                f.cancel()


class Scoring:
    """Validates, scores and logs outputs in a worker thread, one batch at a time, in order; keeps the maps
    of the figure episodes; aggregates each context size when its last episode is scored."""

    def __init__(self, name: str, src: EpisodeSource, log: PartialLog, specs: list[EpisodeSpec],
                 parts: list[list[EpisodeSpec]], figure_keys: set[str], progress: Callable[[int, int], None] | None):
        self.name, self.src, self.log, self.specs, self.parts = name, src, log, specs, parts
        self.figure_keys, self.progress = figure_keys, progress
        self.figure_maps: dict[str, PoseBelief] = {}
        self._pool = ThreadPoolExecutor(2, thread_name_prefix="mcloc-score")
        self._pending: Future | None = None
        self._left = {k: sum(1 for s in specs if s.k == k and s.key() not in log.done) for k in dict.fromkeys(s.k for s in specs)}
        self._aggregates: dict[int, Future] = {}
        for k, n in self._left.items():
            if n == 0:
                self._aggregate_later(k)
        if progress and any(self._left.values()):
            progress(len(log.done), len(specs))

    def _aggregate_later(self, k: int) -> None:
        recs = [self.log.done[s.key()] for s in self.specs if s.k == k]
        self._aggregates[k] = self._pool.submit(aggregate, recs)

    def submit(self, n: int, out: Any) -> None:
        """Score part ``n``'s output after the previous part's (raises that one's error, if any)."""
        prev, self._pending = self._pending, None
        if prev is not None:
            prev.result()
        self._pending = self._pool.submit(self._score, self.parts[n], out)

    def _score(self, part: list[EpisodeSpec], out: Any) -> None:
        keys = tuple(s.key() for s in part)
        belief = validate(self.name, out, keys)
        poses = self.src.poses(part)  # the harness's own copies: nothing a plugin touched
        for i, key in enumerate(keys):
            if key in self.figure_keys:
                self.figure_maps[key] = belief.select(i)
        new = [i for i, key in enumerate(keys) if key not in self.log.done]
        if not new:
            return  # a part re-run for its figures only
        truth, ctx = poses[:, -1], poses[:, :-1]
        scores = score_batch(belief, truth, ctx, POSITION_SCALE)
        self.log.append([{"key": part[i].key(), "k": part[i].k, "scene": part[i].scene, "context": list(part[i].context),
                          "target": part[i].target, "truth": truth[i].tolist(), **scores[i]} for i in new])
        if self.progress:
            self.progress(len(self.log.done), len(self.specs))
        k = part[0].k
        self._left[k] -= len(new)
        if self._left[k] == 0:
            self._aggregate_later(k)

    def finish(self) -> dict[str, dict[str, Any]]:
        """Wait for the last batch; the aggregates per context size."""
        if self._pending is not None:
            self._pending.result()
        return {str(k): f.result() for k, f in self._aggregates.items()}

    def close(self) -> None:
        """Keep what was scored (after a failure too)."""
        if self._pending is not None:
            try:
                self._pending.result()
            except Exception:  # noqa: BLE001 - the failure being raised already names the problem
                pass
        self._pool.shutdown(wait=True)
