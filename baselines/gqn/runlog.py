"""Reading a run's ``log.jsonl`` (one JSON object per logged iteration, as :mod:`.train` writes it) for the
commands that read it back (``bundle``, ``curves``): bounded, and every fault one line naming the file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mcloc.errors import McLocError
from mcloc.files import loads_bounded, not_a_file, read_bounded

LOG = "log.jsonl"


class RunLogError(McLocError):
    """A run folder whose log is missing, too large or not an mcloc-train log."""


def read_log(run: Path | str) -> list[dict[str, Any]]:
    """The records of ``run/log.jsonl``, each a JSON object with an ``iteration``."""
    log = Path(run) / LOG
    why = not_a_file(log, "log file")
    if why:
        raise RunLogError(f"{run} is not an mcloc-train run folder: {log} {why}")
    try:
        text = read_bounded(log, what="training log").decode()
    except UnicodeDecodeError:
        raise RunLogError(f"{log} is not an mcloc-train log (not UTF-8 text)") from None
    rows = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        r = loads_bounded(line, f"{log} line {n}")
        if not isinstance(r, dict) or not isinstance(r.get("iteration"), int):
            raise RunLogError(f"{log} line {n} is not an mcloc-train log record (no iteration)")
        rows.append(r)
    return rows
