"""The results schema: ``results.json`` (typed, versioned, strict JSON) and the ``partial.jsonl`` log a run
appends to and resumes from. Reports and tables read results through :meth:`Results.load`.

``results.json`` holds: ``header`` (:class:`RunHeader`: what was run, on which data, under which protocol:
two runs with equal headers are the same run), ``created`` (UTC date and time), ``versions``,
``metrics`` (each aggregate's description and ``higher_is_better``), ``components``, ``per_context``
aggregates with CIs, ``episodes`` (every episode's frames, truth, estimates and metrics) and ``timing``.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcloc.errors import McLocError
from mcloc.files import read_json, write_text_atomic

from .metrics import METRICS

RESULTS_VERSION = 2
COMPACT = (",", ":")


class ResultsError(McLocError, ValueError):
    """A file is not an mcloc-bench results file of a version this code reads."""


def dumps(obj: Any) -> str:
    """Strict, compact JSON (NaN and infinities are refused, never written)."""
    return json.dumps(obj, separators=COMPACT, allow_nan=False)


@dataclass(frozen=True)
class ModelInfo:
    spec: str                   # what the user typed after --model
    name: str
    kind: str
    target: str                 # the resolved module:Class
    package: str | None         # the distribution that provides it, if installed as one
    package_version: str | None
    config: dict[str, Any]
    device: str
    checkpoint: str | None
    checkpoint_sha256: str | None
    checkpoint_trained_on: str | None = None   # the dataset fingerprint the checkpoint was trained on
    code_sha256: str | None = None             # the plugin's package folder or file (benchmark.plugins.code_sha256)


def same_data(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two runs' datasets hold the same data: the same content fingerprint where both record one, else
    the same file fingerprint (datasets made before content digests; equal files are equal content)."""
    if a.get("content_fingerprint") and b.get("content_fingerprint"):
        return a["content_fingerprint"] == b["content_fingerprint"]
    return a.get("fingerprint") == b.get("fingerprint")


@dataclass(frozen=True)
class RunHeader:
    results_version: int
    protocol: str
    dataset: dict[str, Any]     # root, fingerprint, split, scenes, frames_per_scene, image_size, position_scale
    model: ModelInfo
    seed: int
    contexts: list[int]
    episodes_per_context: int | None
    image_size: int
    search: str | None
    sandbox: dict[str, Any] | None = None   # the limits of the sandbox every plugin process ran in (None: none)

    def to_json(self) -> dict[str, Any]:
        return json.loads(dumps(dataclasses.asdict(self)))

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> RunHeader:
        try:
            return cls(**{**d, "model": ModelInfo(**d["model"])})
        except (TypeError, KeyError) as e:
            raise ResultsError(f"header does not match results version {RESULTS_VERSION}: {e}") from e

    def identity(self) -> dict[str, Any]:
        """What makes two runs the same run: everything but where the data sits and which device ran it."""
        d = self.to_json()
        d["dataset"].pop("root", None)
        if d["dataset"].get("content_fingerprint"):  # the same content is the same data, whatever the files' bytes
            d["dataset"].pop("fingerprint", None)
        d["model"].pop("device", None)
        d["model"].pop("checkpoint", None)  # the path; its sha256 stays
        return d

    def comparable(self) -> dict[str, Any]:
        """What two runs must share to be compared in one table."""
        return {"protocol": self.protocol, "dataset": self.dataset.get("fingerprint"), "seed": self.seed,
                "episodes_per_context": self.episodes_per_context, "search": self.search}


@dataclass
class Results:
    header: RunHeader
    created: str
    versions: dict[str, str]
    metrics: dict[str, dict[str, Any]]
    components: dict[str, bool]
    per_context: dict[str, dict[str, Any]]
    episodes: list[dict[str, Any]]
    timing: dict[str, Any]

    @classmethod
    def load(cls, path: Path | str) -> Results:
        """Read and check a results file; :class:`ResultsError` names what is wrong."""
        try:
            d = read_json(path, "results file")
        except McLocError as e:
            raise ResultsError(f"{path}: not an mcloc-bench results file ({e})") from e
        if not isinstance(d, dict) or "header" not in d or not isinstance(d["header"], dict):
            raise ResultsError(f"{path}: not an mcloc-bench results file (no header)")
        v = d["header"].get("results_version")
        if v != RESULTS_VERSION:
            raise ResultsError(f"{path}: results version {v!r}, this mcloc-bench reads version {RESULTS_VERSION}")
        fields = [f.name for f in dataclasses.fields(cls)]
        missing = [f for f in fields if f not in d]
        if missing:
            raise ResultsError(f"{path}: not a complete results file (missing {', '.join(missing)})")
        return cls(**{**{f: d[f] for f in fields}, "header": RunHeader.from_json(d["header"])})

    def write(self, path: Path, encoded_episodes: list[str] | None = None) -> None:
        """Write atomically as strict compact JSON; ``encoded_episodes``: the episodes' JSON already encoded
        (for ``partial.jsonl``), spliced in rather than encoded again."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("episodes", "timing")}
        d["header"] = self.header.to_json()
        eps = encoded_episodes if encoded_episodes is not None else [dumps(e) for e in self.episodes]
        write_text_atomic(path, f'{dumps(d)[:-1]},"episodes":[{",".join(eps)}],"timing":{dumps(self.timing)}}}')


def metric_info() -> dict[str, dict[str, Any]]:
    return {n: {"description": m.description, "higher_is_better": m.higher_is_better} for n, m in METRICS.items()}


def now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


_CRC = '{"crc32":"'
_EPISODE = '","episode":'


def partial_line(encoded: str) -> str:
    """A scored episode's line in ``partial.jsonl``: its JSON ``encoded`` with the CRC-32 of those characters,
    ``{"crc32":"<8 hex>","episode":<encoded>}``, so a line changed on disk is found on resume."""
    return f"{_CRC}{zlib.crc32(encoded.encode()):08x}{_EPISODE}{encoded}}}"


def read_partial_line(line: str, n: int, path: Path) -> dict[str, Any]:
    """The episode record of line ``n`` of ``path``, checked against its CRC; :class:`ResultsError` otherwise."""
    at = len(_CRC) + 8
    enc = line[at + len(_EPISODE):-1]
    ok = (line.startswith(_CRC) and line[at:at + len(_EPISODE)] == _EPISODE and line.endswith("}")
          and line[len(_CRC):at] == f"{zlib.crc32(enc.encode()):08x}")
    rec = None
    if ok:
        try:
            rec = json.loads(enc)
        except ValueError:
            rec = None
    if not isinstance(rec, dict) or not isinstance(rec.get("key"), str):
        raise ResultsError(f"{path} line {n} is corrupted (it does not match the checksum written with it): delete "
                           "that line to score its episode again, or remove the file to score the whole run again")
    return rec


class PartialLog:
    """``partial.jsonl``: the header on the first line, then one scored episode per line, flushed per batch.

    Opening it resumes: a header for other arguments is refused, a last line cut short by a kill is
    truncated away (its episodes are scored again), and the episodes already scored are returned.

    Beside it ``partial.time.json`` keeps the wall seconds of the run's parts so far, rewritten per batch, so
    that the finished run can report its time over every part (:attr:`earlier_s`, :attr:`parts`). It is
    written when a part opens the log too, so a part stopped at any point, even between a batch's lines and
    their times, is counted; a part's time after its last write (a stop, a kill) is not."""

    def __init__(self, path: Path, header: RunHeader, started: float | None = None):
        """``started``: the ``time.perf_counter()`` at which this part of the run began (default: now)."""
        self.path = path
        self.time_path = path.with_name(path.stem + ".time.json")
        self._started = time.perf_counter() if started is None else started
        self.done: dict[str, dict[str, Any]] = {}
        self.encoded: dict[str, str] = {}
        if path.is_symlink() or (path.exists() and not path.is_file()):
            raise ResultsError(f"{path} is not a regular file, so it is not a partial log of a run: remove it")
        #: wall seconds of the earlier parts (None when they are not known: a log written without its times)
        self.earlier_s: float | None = 0.0
        self.parts: int | None = 1  # this part included
        if path.exists():
            self._resume(header)
            self.earlier_s, self.parts = self._earlier_parts()
        else:
            write_text_atomic(path, dumps(header.to_json()) + "\n")
        self._write_times()
        self._f = open(path, "a")

    def _earlier_parts(self) -> tuple[float | None, int | None]:
        try:
            t = json.loads(self.time_path.read_text()) if self.time_path.is_file() else None
        except (OSError, ValueError):
            t = None
        ok = (isinstance(t, dict) and isinstance(t.get("seconds"), int | float) and isinstance(t.get("parts"), int)
              and 0 <= t["seconds"] < float("inf") and t["parts"] >= 1)
        return (float(t["seconds"]), t["parts"] + 1) if ok else (None, None)

    def all_parts_s(self, this_part_s: float) -> float | None:
        """The run's wall seconds over every part, this one taking ``this_part_s``; None if an earlier one's is
        not known."""
        return None if self.earlier_s is None else self.earlier_s + this_part_s

    def _resume(self, header: RunHeader) -> None:
        with open(self.path, "rb") as f:
            data = f.read()
        good = data.rfind(b"\n") + 1  # everything after the last newline was cut short
        lines = data[:good].decode().splitlines()
        try:
            old = RunHeader.from_json(json.loads(lines[0])) if lines else None
        except (ValueError, ResultsError):
            old = None
        if old is None or old.identity() != header.identity():
            raise ResultsError(f"{self.path} holds an unfinished run with other arguments; re-run with those "
                               "arguments to finish it, or remove it")
        for n, line in enumerate(lines[1:], start=2):
            rec = read_partial_line(line, n, self.path)
            self.done[rec["key"]], self.encoded[rec["key"]] = rec, dumps(rec)
        if good < len(data):
            with open(self.path, "r+b") as f:
                f.truncate(good)
                os.fsync(f.fileno())

    def append(self, records: list[dict[str, Any]]) -> None:
        lines = [dumps(r) for r in records]
        self._f.write("".join(partial_line(line) + "\n" for line in lines))
        self._f.flush()  # in the OS's hands: survives the process being killed
        for r, line in zip(records, lines, strict=True):
            self.done[r["key"]], self.encoded[r["key"]] = r, line
        self._write_times()

    def _write_times(self) -> None:
        so_far = self.all_parts_s(time.perf_counter() - self._started)
        if so_far is not None:
            write_text_atomic(self.time_path, dumps({"seconds": so_far, "parts": self.parts}))

    def close(self) -> None:
        self._f.close()

    def remove(self) -> None:
        self.close()
        self.path.unlink()
        self.time_path.unlink(missing_ok=True)
