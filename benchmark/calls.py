"""Calling a localizer and checking what it returns; failures become errors naming the plugin and episode.

Used by the harness (in the plugin's thread) and by the checker, so both call plugins the same way.
"""

from __future__ import annotations

import time
from typing import Any

from .api import GenerativeLocalizer, Localizer, LocalizerError
from .belief import BeliefError, PoseBelief
from .episodes import EpisodeBatch
from .search import Conditioning, SearchScores, SearchStats, search_scores


def _what(e: BaseException) -> str:
    if isinstance(e, ValueError) and "read-only" in str(e):
        return ("tried to write into its inputs, which are read-only (the harness scores from its own copies): "
                f"copy an array before changing it ({e})")
    return f"raised {type(e).__name__}: {e}"


def _span(keys: tuple[str, ...]) -> str:
    return keys[0] if len(keys) == 1 else f"{keys[0]}..{keys[-1]}"


class Caller:
    """Calls one localizer on batches (a generative one through the grid search) and times the calls."""

    def __init__(self, loc: Localizer, search: str = "full", chunk: int | None = None):
        self.loc, self.search, self._chunk = loc, search, chunk
        self.model_seconds = 0.0
        self.stats = SearchStats()

    def chunk(self, batch_size: int) -> int:
        """Candidates per episode per call: ``chunk`` if given, else what the plugin's ``max_candidates`` allows."""
        if self._chunk is not None:
            return self._chunk
        return max(1, int(getattr(self.loc, "max_candidates", 32768)) // max(batch_size, 1))

    def _call(self, batch: EpisodeBatch, conditioning: Conditioning | None) -> PoseBelief | SearchScores:
        if isinstance(self.loc, GenerativeLocalizer):
            if conditioning is None:
                raise ValueError("a generative localizer needs the search's conditioning")
            before = self.stats.seconds
            try:
                return search_scores(self.loc, batch, conditioning, mode=self.search, chunk=self.chunk(batch.size),
                                     stats=self.stats)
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
        try:
            return self._call(batch, conditioning)
        except Exception as e:
            culprit = self._find_failing(batch, subset)
            raise LocalizerError(f"plugin {self.loc.name!r} {_what(e)} (episode {culprit})") from e

    def _find_failing(self, batch: EpisodeBatch, subset: Any) -> str:
        for i in range(batch.size):
            try:
                self._call(batch.subset([i]), subset(i) if subset else None)
            except Exception:  # noqa: BLE001 - we are looking for the episode that fails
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
