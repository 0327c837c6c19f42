"""Calling a localizer and checking what it returns; failures become errors naming the plugin and episode.

Used by the harness (in the plugin's thread) and by the checker, so both call plugins the same way.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Iterator
from typing import Any

from mcloc.signals import stops_handled

from .api import GenerativeLocalizer, Localizer, LocalizerError
from .belief import BeliefError, PoseBelief
from .episodes import EpisodeBatch
from .search import (
    DEFAULT_MODE,
    Conditioning,
    SearchInput,
    SearchPlan,
    SearchScores,
    SearchStats,
    one_search,
    plan_of,
    search_scores,
)


def _what(e: BaseException) -> str:
    if isinstance(e, ValueError) and "read-only" in str(e):
        return ("tried to write into its inputs, which are read-only (the harness scores from its own copies): "
                f"copy an array before changing it ({e})")
    return f"raised {type(e).__name__}: {e}"


def _span(keys: tuple[str, ...]) -> str:
    return keys[0] if len(keys) == 1 else f"{keys[0]}..{keys[-1]}"


USER_STOP = threading.Event()  # set by :func:`stop_noted`'s handler: a KeyboardInterrupt that was the user's


@contextlib.contextmanager
def stop_noted() -> Iterator[None]:
    """While inside: Ctrl-C (SIGINT) and SIGTERM raise KeyboardInterrupt and set :data:`USER_STOP`, so that a
    plugin call the stop lands in is not blamed on the plugin. Only in the main thread, and each signal only over
    its default handler."""
    def noted(signum: int, frame: Any) -> None:
        USER_STOP.set()
        raise KeyboardInterrupt

    USER_STOP.clear()
    try:
        with stops_handled(noted, only_over_default=True):
            yield
    finally:
        USER_STOP.clear()


class CallTimeout(BaseException):
    """Raised in the plugin's thread when a call outlives ``--call-timeout`` (a BaseException, so that a
    plugin's ``except Exception`` does not swallow it)."""


class Caller:
    """Calls one localizer on batches (a generative one through the grid search its :class:`SearchPlan` names)
    and times the calls. The plan's ``call_timeout``: seconds each batch's output may take (one ``localize``
    call, or one batch's grid search); past it the call is stopped (SIGALRM, in the main thread) and becomes the
    plugin's error."""

    def __init__(self, loc: Localizer, plan: SearchPlan | str = DEFAULT_MODE):
        self.loc, self.plan = loc, plan_of(plan)
        self.model_seconds = 0.0
        self.stats = SearchStats()

    def _call(self, batch: EpisodeBatch, conditioning: Conditioning | None) -> PoseBelief | SearchScores:
        if isinstance(self.loc, GenerativeLocalizer):
            if conditioning is None:
                raise ValueError("a generative localizer needs the search's conditioning")
            before = self.stats.seconds
            try:
                return search_scores(self.loc, batch, conditioning, self.plan, self.stats)
            finally:
                self.model_seconds += self.stats.seconds - before
        t = time.perf_counter()
        try:
            return self.loc.localize(batch)  # type: ignore[attr-defined]
        finally:
            self.model_seconds += time.perf_counter() - t

    def output(self, batch: EpisodeBatch, conditioning: Any = None, subset: Any = None) -> PoseBelief | SearchScores:
        """The plugin's output for ``batch``. If it raises, its episodes are retried one by one to name the
        one that fails; ``subset(i)`` gives episode i's conditioning for that."""
        return self._guarded(batch, lambda: self._call(batch, conditioning),
                             lambda sub, cond: self._call(sub, cond), subset)

    @contextlib.contextmanager
    def _limit(self) -> Iterator[None]:
        if not self.plan.call_timeout:
            yield
            return
        if threading.current_thread() is not threading.main_thread():
            raise LocalizerError("--call-timeout needs the plugin to run in the main thread")

        def alarm(signum: int, frame: Any) -> None:
            raise CallTimeout

        old = signal.signal(signal.SIGALRM, alarm)
        signal.setitimer(signal.ITIMER_REAL, float(self.plan.call_timeout))
        try:
            yield
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)

    def one_search(self, which: str, batch: EpisodeBatch, inp: SearchInput) -> tuple[Any, ...]:
        """One search (``which``: ``"xy"`` or ``"yaw"``) of a generative localizer for ``batch``, with that
        search's conditioning alone: what :func:`benchmark.search.one_search` returns. Failures
        become errors naming the plugin and the episode, as in :meth:`output`."""
        def run(b: EpisodeBatch, i: SearchInput) -> tuple[Any, ...]:
            before = self.stats.seconds
            try:
                return one_search(which, self.loc, b, i, self.plan, self.stats)  # type: ignore[arg-type]
            finally:
                self.model_seconds += self.stats.seconds - before

        def one(j: int) -> Any:
            return lambda _which: SearchInput(inp.cond[j:j + 1])

        return self._guarded(batch, lambda: run(batch, inp),
                             lambda sub, cond: run(sub, cond(which)), one)

    def _guarded(self, batch: EpisodeBatch, call: Any, retry: Any, subset: Any) -> Any:
        name = self.loc.name
        try:
            with self._limit():
                return call()
        except CallTimeout:
            raise LocalizerError(f"plugin {name!r} took longer than --call-timeout {self.plan.call_timeout:g} s on "
                                 f"episodes {_span(batch.keys)}; the episodes scored before are kept: rerun the same "
                                 "command to resume (with a longer --call-timeout)") from None
        except (SystemExit, KeyboardInterrupt) as e:
            if isinstance(e, KeyboardInterrupt) and USER_STOP.is_set():
                raise  # the user's Ctrl-C or SIGTERM: the run stops, resumably (harness.Interrupted)
            raise LocalizerError(f"plugin {name!r} raised {type(e).__name__}({e}) on episodes {_span(batch.keys)}: a "
                                 "plugin must not exit or interrupt the run; the episodes scored before are kept") from None
        except Exception as e:
            culprit = self._find_failing(batch, subset, retry)
            raise LocalizerError(f"plugin {name!r} {_what(e)} (episode {culprit})") from e

    def _find_failing(self, batch: EpisodeBatch, subset: Any, retry: Any = None) -> str:
        retry = retry or self._call
        for i in range(batch.size):
            try:
                with self._limit():
                    retry(batch.subset([i]), subset(i) if subset else None)
            except (Exception, CallTimeout, SystemExit):  # noqa: BLE001 - we are looking for the episode that fails
                return batch.keys[i]
        return f"{_span(batch.keys)} (only together)"


def validate(name: str, out: Any, keys: tuple[str, ...]) -> PoseBelief:
    """The checked belief (maps assembled from a grid search's scores); errors name the plugin and episode."""
    if not isinstance(out, PoseBelief | SearchScores):
        raise LocalizerError(f"plugin {name!r} returned {type(out).__name__}, not a PoseBelief (episodes {_span(keys)})")
    try:
        if isinstance(out, SearchScores):
            out.check()  # then the maps the search builds are normalized: no need to sum them again
            return out.belief()
        out.validate(len(keys))
    except BeliefError as e:
        where = keys[e.episode] if e.episode is not None else _span(keys)
        raise LocalizerError(f"plugin {name!r}, episode {where}: {e}") from e
    return out
