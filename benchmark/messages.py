"""The messages between the plugin's process and the benchmark's worker (:mod:`benchmark.pipeline`), one small
frozen dataclass each, sent over a pipe (pickled; arrays travel in shared slots, not in messages)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any


# plugin side -> worker
@dataclass(frozen=True)
class FreeBatch:
    """The plugin side has copied batch slot ``slot`` out: the loader may fill it again."""

    slot: int


@dataclass(frozen=True)
class AskConditioning:
    """A search of batch ``n`` asks for its conditioning on ``which`` (for episode ``i`` alone, or all)."""

    n: int
    which: str
    i: int | None


@dataclass(frozen=True)
class Output:
    """The plugin's output for batch ``n``, in output slot ``slot`` (``body``: what reads it back)."""

    n: int
    slot: int
    body: Any


@dataclass(frozen=True)
class End:
    """Every batch was sent; the plugin's timing."""

    timing: dict[str, Any]


@dataclass(frozen=True)
class Stop:
    """The plugin side failed: score what was sent, keep it, and end."""


# worker -> plugin side
@dataclass(frozen=True)
class BatchReady:
    """Batch ``n`` is in batch slot ``slot`` (``meta``: its arrays' layout), with its episode keys."""

    n: int
    slot: int
    meta: Any
    keys: tuple[str, ...]


@dataclass(frozen=True)
class Conditioning:
    """The answer to :class:`AskConditioning`."""

    inp: Any


@dataclass(frozen=True)
class FreeOutput:
    """The worker has copied output slot ``slot`` out."""

    slot: int


@dataclass(frozen=True)
class Done:
    """The run is finished (``path``: results.json; None after a :class:`Stop`)."""

    path: Path | None


@dataclass(frozen=True)
class Failed:
    """The worker failed with ``error`` (raised on the plugin side)."""

    error: BaseException


# inside the worker: what its receiving and loading threads hand its main thread
@dataclass(frozen=True)
class Received:
    """Output of batch ``n``, copied out of its slot."""

    n: int
    out: Any


@dataclass(frozen=True)
class Gone:
    """A thread of the worker failed, or the plugin side is gone."""

    error: BaseException
