"""``run(...)``: score a localizer on the protocol's episodes; the ``mcloc-bench run`` CLI wraps this.

Results go to ``OUT/<model name>/``: ``results.json`` (versions, protocol, dataset fingerprint, seed, model
config, per-episode estimates and metrics, aggregates with CIs, timing), ``table.md``, ``table.csv`` and
``figures/``. Scored episodes are appended to ``partial.jsonl`` as they finish; an interrupted run leaves no
results file and a re-run with the same arguments resumes from the episodes already scored.
"""

from __future__ import annotations

import json
import platform
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from walker.files import write_text_atomic

from .api import GenerativeLocalizer, Localizer, LocalizerError
from .belief import BeliefError, PoseBelief
from .episodes import DEFAULT_CONTEXTS, DEFAULT_IMAGE_SIZE, DEFAULT_SEED, PROTOCOL, EpisodeBatch, EpisodeSource, EpisodeSpec
from .metrics import aggregate, score_batch
from .registry import resolve
from .search import SearchScores, SearchStats, full_candidates, search_scores

RESULTS_VERSION = 1
COMPACT = (",", ":")


class BenchError(Exception):
    """Bad arguments or an output folder holding another run (the CLI exits with code 2)."""


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("mcloc", "numpy", "torch", "h5py"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "absent"
    return out


def make_localizer(model: str, config: dict[str, Any] | None = None, device: str = "cpu",
                   checkpoint: Path | str | None = None) -> Localizer:
    """Resolve ``model`` (name, module:Class or file.py:Class) and build it with ``config`` on ``device``."""
    if device not in ("cpu",) and not device.startswith("cuda"):
        raise BenchError(f"--device must be cpu or cuda[:N], got {device!r}")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise BenchError(f"--device {device}: no CUDA device is available here")
    cls = resolve(model)
    loc = cls(config=config, device="cuda" if device.startswith("cuda") and "cuda" in cls.devices else device)
    if checkpoint is not None:
        p = Path(checkpoint)
        if not p.exists():
            raise BenchError(f"--checkpoint {p} does not exist")
        loc.load_checkpoint(p)
    return loc


class Scorer:
    """Calls a localizer on batches, turning its failures into errors that name the plugin and episode."""

    def __init__(self, loc: Localizer, search: str, chunk: int):
        self.loc, self.search, self.chunk = loc, search, chunk
        self.model_seconds = 0.0
        self.stats = SearchStats()

    def _call(self, batch: EpisodeBatch, truth: np.ndarray, candidates: Any = None) -> PoseBelief | SearchScores:
        if isinstance(self.loc, GenerativeLocalizer):
            before = self.stats.seconds
            scores = search_scores(self.loc, batch, truth, mode=self.search, chunk=self.chunk, stats=self.stats,
                                   candidates=candidates)
            self.model_seconds += self.stats.seconds - before
            return scores
        t = time.perf_counter()
        belief = self.loc.localize(batch)  # type: ignore[attr-defined]
        self.model_seconds += time.perf_counter() - t
        return belief

    def beliefs(self, batch: EpisodeBatch, truth: np.ndarray) -> PoseBelief:
        """The plugin's validated beliefs for a batch."""
        return self.validate(self.run_model(batch, truth), batch)

    def run_model(self, batch: EpisodeBatch, truth: np.ndarray, candidates: Any = None) -> PoseBelief | SearchScores:
        """Call the plugin (or feed it the grid search's candidates, ``candidates`` if built ahead); its
        exceptions name the failing episode. A generative plugin's scores become maps in :meth:`validate`."""
        try:
            return self._call(batch, truth, candidates)
        except Exception as e:
            culprit = self._find_failing(batch, truth)
            raise LocalizerError(f"plugin {self.loc.name!r} raised {type(e).__name__}: {e} (episode {culprit})") from e

    def validate(self, belief: PoseBelief | SearchScores, batch: EpisodeBatch) -> PoseBelief:
        """The checked belief (maps assembled from a grid search's scores); errors name plugin and episode."""
        name = self.loc.name
        if not isinstance(belief, PoseBelief | SearchScores):
            raise LocalizerError(f"plugin {name!r} returned {type(belief).__name__}, not a PoseBelief "
                                 f"(episodes {batch.specs[0].key()}..{batch.specs[-1].key()})")
        try:
            if isinstance(belief, SearchScores):
                belief.check()  # then the maps the search builds are normalized: no need to sum them again
                return belief.belief()
            belief.validate(batch.size)
        except BeliefError as e:
            m = re.search(r"episode (\d+)", str(e))
            where = batch.specs[int(m.group(1))].key() if m else f"{batch.specs[0].key()}..{batch.specs[-1].key()}"
            what = re.sub(r" of episode \d+", "", str(e))
            raise LocalizerError(f"plugin {name!r}, episode {where}: {what}") from e
        return belief

    def _find_failing(self, batch: EpisodeBatch, truth: np.ndarray) -> str:
        for i in range(batch.size):
            try:
                self._call(batch.subset([i]), truth[i:i + 1])
            except Exception:  # noqa: BLE001 - we are looking for the episode that fails
                return batch.specs[i].key()
        return f"{batch.specs[0].key()}..{batch.specs[-1].key()} (only together)"


def _read_partial(path: Path) -> tuple[dict[str, Any] | None, dict[str, dict[str, Any]]]:
    if not path.exists():
        return None, {}
    header, recs = None, {}
    with open(path) as f:
        for n, line in enumerate(f):
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by a kill: that batch is scored again
            if n == 0:
                header = obj
            else:
                recs[obj["key"]] = obj
    return header, recs


def run(model: str, data: Path | str, out: Path | str = "results", contexts: tuple[int, ...] = DEFAULT_CONTEXTS,
        episodes: int | None = None, device: str = "cpu", checkpoint: Path | str | None = None,
        config: dict[str, Any] | None = None, batch_size: int = 16, search: str = "full", seed: int = DEFAULT_SEED,
        image_size: int = DEFAULT_IMAGE_SIZE, figures: int = 4, chunk: int = 2048, use_cache: bool = True,
        progress: Callable[[int, int], None] | None = None) -> Path:
    """Benchmark ``model`` on ``data``'s test split; returns the path of ``results.json``."""
    if batch_size < 1:
        raise BenchError(f"--batch-size must be >= 1, got {batch_size}")
    if episodes is not None and episodes < 1:
        raise BenchError(f"--episodes must be >= 1, got {episodes}")
    if search not in ("full", "coarse"):
        raise BenchError(f"--search must be full or coarse, got {search!r}")
    if not (Path(data) / "manifest.json").exists():
        raise BenchError(f"--data {data}: not a dataset folder (no manifest.json)")
    t_start = time.perf_counter()
    loc = make_localizer(model, config, device, checkpoint)
    try:
        src = EpisodeSource(data, image_size=image_size, use_cache=use_cache)
    except ValueError as e:
        raise BenchError(str(e)) from e
    try:
        specs = src.specs(tuple(contexts), seed, episodes)
    except ValueError as e:
        raise BenchError(str(e)) from e
    header = {"results_version": RESULTS_VERSION, "protocol": PROTOCOL, "dataset": src.describe(),
              "model": {"spec": model, "name": loc.name, "kind": loc.kind, "config": loc.config, "device": loc.device,
                        "checkpoint": str(checkpoint) if checkpoint else None},
              "seed": seed, "contexts": list(contexts), "episodes_per_context": episodes, "image_size": image_size,
              "search": search if loc.kind == "generative" else None}
    run_dir = Path(out) / re.sub(r"[^A-Za-z0-9_.-]+", "_", loc.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    results_path, partial_path = run_dir / "results.json", run_dir / "partial.jsonl"
    same = json.loads(json.dumps(header))
    if results_path.exists():
        old = json.loads(results_path.read_text())
        if old.get("header") == same:
            return results_path
        raise BenchError(f"{results_path} holds a run with other arguments; use another --out or remove it")
    prev, done = _read_partial(partial_path)
    encoded: dict[str, str] = {}  # key -> the JSON of episodes scored in this run
    if prev is not None and prev != same:
        raise BenchError(f"{partial_path} holds an unfinished run with other arguments; re-run with those "
                         "arguments to finish it, or remove it")
    if prev is None:
        write_text_atomic(partial_path, json.dumps(same) + "\n")
    scorer = Scorer(loc, search, chunk)
    todo = [s for s in specs if s.key() not in done]
    n_done = len(specs) - len(todo)
    if progress and todo:
        progress(n_done, len(specs))
    parts: list[list[EpisodeSpec]] = []
    last_part: dict[int, int] = {}  # k -> index of its last part
    for k in contexts:
        ks = [s for s in todo if s.k == k]
        parts += [ks[b0:b0 + batch_size] for b0 in range(0, len(ks), batch_size)]
        if ks:
            last_part[k] = len(parts) - 1
    scale = src.data.position_scale
    ahead = loc.kind == "generative" and search == "full"

    def load(part: list[EpisodeSpec]) -> tuple[EpisodeBatch, np.ndarray, Any]:
        """A batch, its truth and (full search) its candidates, built in a worker thread."""
        batch, truth = src.load(part)
        return batch, truth, full_candidates(truth) if ahead else None

    def score(part: list[EpisodeSpec], batch: EpisodeBatch, truth: np.ndarray, out: PoseBelief | SearchScores,
              f: Any) -> list[tuple[dict[str, Any], str]]:
        """Validate, score and append one batch's records; returns each with its JSON line (in a worker
        thread; one batch at a time, in order)."""
        belief = scorer.validate(out, batch)
        scores = score_batch(belief, truth, batch.context_poses, scale)
        recs = [{"key": s.key(), "k": s.k, "scene": s.scene, "context": list(s.context), "target": s.target,
                 "truth": t, **m} for s, t, m in zip(part, truth.tolist(), scores, strict=True)]
        lines = [json.dumps(rec, separators=COMPACT) for rec in recs]
        f.write("".join(line + "\n" for line in lines))
        f.flush()  # in the OS's hands: survives the process being killed (a cut last line is scored again)
        return list(zip(recs, lines, strict=True))

    # A pipeline: the next batch loads, and the previous one is validated, scored and written, while the
    # plugin works on the current one (in this thread: plugins need not be thread-safe). A context size's
    # aggregate is computed as soon as its last episode is scored.
    from concurrent.futures import Future, ThreadPoolExecutor

    with open(partial_path, "a") as f, ThreadPoolExecutor(3) as pool:
        aggregates: dict[int, Future] = {}

        def aggregate_later(k: int) -> None:
            aggregates[k] = pool.submit(aggregate, [done[s.key()] for s in specs if s.k == k])

        def collect(fut: Future | None, n: int) -> None:
            nonlocal n_done
            if fut is None:
                return
            recs = fut.result()  # raises the batch's validation error, naming plugin and episode
            for rec, line in recs:
                done[rec["key"]], encoded[rec["key"]] = rec, line
            n_done += len(recs)
            if progress:
                progress(n_done, len(specs))
            k = parts[n][0].k
            if last_part[k] == n:
                aggregate_later(k)

        for k in dict.fromkeys(contexts):
            if k not in last_part:  # every episode of k was scored before a resume
                aggregate_later(k)
        pending: Future | None = None
        loading = pool.submit(load, parts[0]) if parts else None
        for n, part in enumerate(parts):
            batch, truth, cands = loading.result()  # type: ignore[union-attr]
            if n + 1 < len(parts):
                loading = pool.submit(load, parts[n + 1])
            try:
                out = scorer.run_model(batch, truth, cands)
            except BaseException:
                collect(pending, n - 1)  # keep what was scored before the failure
                raise
            collect(pending, n - 1)
            pending = pool.submit(score, part, batch, truth, out, f)
        collect(pending, len(parts) - 1)
        per_k = {str(k): aggregates[k].result() for k in contexts}
    records = [done[s.key()] for s in specs]
    total = time.perf_counter() - t_start
    timing = {"total_s": total, "model_s": scorer.model_seconds,
              "harness_s": total - scorer.model_seconds, "episodes_scored_now": len(todo),
              "model_s_per_episode": scorer.model_seconds / max(len(todo), 1)}
    if loc.kind == "generative":
        timing["candidates"] = scorer.stats.candidates
        timing["candidates_per_s"] = scorer.stats.candidates / scorer.stats.seconds if scorer.stats.seconds else None
    results = {"header": same, "versions": _versions(), "components": _components(records),
               "per_context": per_k, "episodes": records, "timing": timing}
    from .report import markdown_table, write_csv, write_figures

    write_text_atomic(run_dir / "table.md", markdown_table(results))
    write_csv(run_dir / "table.csv", results)
    if figures > 0:
        first = [s for s in specs if s.k == max(contexts)][:figures]
        batch, truth = src.load(first)
        write_figures(run_dir / "figures", loc.name, batch, truth, scorer.beliefs(batch, truth), records_for(first, done))
    # The episodes' JSON was encoded once, for partial.jsonl: splice it in rather than encode it again.
    head = json.dumps({k: v for k, v in results.items() if k not in ("episodes", "timing")}, separators=COMPACT)
    episodes_json = ",".join(encoded.get(s.key()) or json.dumps(done[s.key()], separators=COMPACT) for s in specs)
    write_text_atomic(results_path, f'{head[:-1]},"episodes":[{episodes_json}],"timing":'
                                    f'{json.dumps(timing, separators=COMPACT)}}}')
    partial_path.unlink()
    return results_path


def records_for(specs: list[EpisodeSpec], done: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    return [done[s.key()] for s in specs]


def _components(records: list[dict[str, Any]]) -> dict[str, bool]:
    r = records[0] if records else {}
    return {"xy": "xy_est" in r, "z": "z_est" in r, "yaw": "yaw_est" in r, "pitch": "pitch_est" in r}
