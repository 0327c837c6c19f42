"""The settings of a benchmark run: one frozen dataclass, the single source of ``mcloc-bench run``'s options
(:mod:`benchmark.cli` builds them from its fields' metadata) and of the run's argument checks
(:meth:`BenchConfig.check`). The search's settings travel together, as the nested
:class:`~benchmark.search.SearchPlan`."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from mcloc.dask_client import BACKENDS, check_scheduler_address
from mcloc.values import check_context_sizes

from .episodes import DEFAULT_CONTEXTS, DEFAULT_IMAGE_SIZE, DEFAULT_SEED
from .plugins import BenchError
from .sandbox import Sandbox
from .search import MODES, SearchPlan


def opt(help: str, flag: str | None = None) -> dict[str, Any]:
    """Field metadata of a setting that ``mcloc-bench run`` takes as an option (``flag``: when not the field's
    name with dashes)."""
    return {"help": help, "flag": flag}


SEARCH_HELP = {
    "mode": opt("grid search for generative models: refined gives the full search's maps within a measured bound, "
                "scoring where the likelihood is too rough to interpolate: a seventh of the full search on a smooth "
                "one, most of it on a rough one (docs/benchmark.md)", "--search"),
    "call_timeout": opt("seconds one batch's plugin output may take; past it the run stops with the plugin's error "
                        "(rerun to resume) [default: no limit]"),
}
"""The :class:`SearchPlan` fields that are ``mcloc-bench run`` options (the others are the library's)."""
SEARCH_CHOICES = {"mode": MODES}
SANDBOX_HELP = {
    "memory_mb": opt("address space of each sandboxed plugin process, in MiB", "--sandbox-memory"),
    "processes": opt("processes and threads of each sandboxed plugin process, all it starts included",
                     "--sandbox-processes"),
    "open_files": opt("open files of each sandboxed plugin process", "--sandbox-files"),
}
"""The :class:`Sandbox` fields that are ``mcloc-bench run`` options."""


@dataclass(frozen=True)
class BenchConfig:
    """What a run is asked. Paths, the context sizes and a search mode given as a bare name are normalized on
    construction; :meth:`check` raises :class:`~benchmark.plugins.BenchError` naming the first bad option."""

    model: str = field(metadata=opt("registered name, package.module:Class or path/to/file.py:Class"))
    data: Path = field(default=Path("data"), metadata=opt("dataset folder (mcloc-gen output)"))
    out: Path = field(default=Path("results"), metadata=opt("results folder: OUT/<model name>/"))
    contexts: tuple[int, ...] = field(default=DEFAULT_CONTEXTS, metadata=opt("context sizes k"))
    episodes: int | None = field(default=None, metadata=opt("first N test scenes per context size [default: all]"))
    device: str = field(default="cpu", metadata=opt("cpu or cuda[:N]"))
    checkpoint: Path | None = field(default=None, metadata=opt(
        "trained weights [default: the checkpoint the model ships, if any]"))
    config: dict[str, Any] = field(default_factory=dict, metadata=opt(
        "JSON object (or @file.json) merged over the model's defaults"))
    batch_size: int | None = field(default=None, metadata=opt(
        "episodes per localizer call [default: 16; for a generative model 1 on the CPU, 4 on a GPU]"))
    search: SearchPlan = SearchPlan()
    workers: int | None = field(default=None, metadata=opt(
        "x, y search processes for a generative model, one thread each, beside one yaw search process "
        "[default: one per core; 1 with --device cuda]"))
    seed: int = field(default=DEFAULT_SEED, metadata=opt("protocol seed (keep 0 to compare with others)"))
    figures: int = field(default=4, metadata=opt("Figure-4 plots for the first N episodes"))
    use_cache: bool = field(default=True, metadata=opt(
        "decode frames every time instead of using the downscaled cache", "--no-cache"))
    backend: str = field(default="local", metadata=opt("dask: spread the batches over a Dask cluster's workers"))
    scheduler: str | None = field(default=None, metadata=opt(
        "Dask scheduler address for --backend dask [default: a LocalCluster on this machine]"))
    sandbox: bool = field(default=False, metadata=opt(
        "run every process that executes plugin code in a bubblewrap sandbox: no network, no other process, none "
        "of the file system but the Python environment and the plugin (docs/plugins.md, Submitting)"))
    limits: Sandbox = Sandbox()
    image_size: int = DEFAULT_IMAGE_SIZE

    CHOICES = {"backend": BACKENDS}

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "data", Path(self.data))
        set_(self, "out", Path(self.out))
        if self.checkpoint is not None:
            set_(self, "checkpoint", Path(self.checkpoint))
        set_(self, "contexts", tuple(self.contexts))
        set_(self, "config", dict(self.config or {}))
        if isinstance(self.search, str):
            set_(self, "search", SearchPlan(self.search))

    @property
    def box(self) -> Sandbox | None:
        """The sandbox plugin processes run in, or None."""
        return self.limits if self.sandbox else None

    def check(self) -> None:
        """Raise :class:`BenchError` naming the first bad option (before any work: nothing is written)."""
        if self.backend not in BACKENDS:
            raise BenchError(f"--backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.scheduler is not None and self.backend != "dask":
            raise BenchError("--scheduler needs --backend dask")
        if self.scheduler is not None and self.workers is not None:
            raise BenchError("--workers has no effect with --scheduler (the cluster's workers do the work): drop it")
        if self.scheduler is not None:
            check_scheduler_address(self.scheduler, BenchError)
        if not 0 <= self.seed < 2**63:
            raise BenchError(f"--seed must be in [0, 2^63), got {self.seed}")
        try:
            check_context_sizes(self.contexts)
        except ValueError as e:
            raise BenchError(str(e)) from None
        if (why := self.search.problem()) is not None:
            raise BenchError(why)
        if (why := self.limits.problem()) is not None:
            raise BenchError(why)
        if self.batch_size is not None and self.batch_size < 1:
            raise BenchError(f"--batch-size must be >= 1, got {self.batch_size}")
        if self.episodes is not None and self.episodes < 1:
            raise BenchError(f"--episodes must be >= 1, got {self.episodes}")
        if self.workers is not None and self.workers < 1:
            raise BenchError(f"--workers must be >= 1, got {self.workers}")
        if self.figures < 0:
            raise BenchError(f"--figures must be >= 0, got {self.figures}")
        if self.out.exists() and not self.out.is_dir():
            raise BenchError(f"--out {self.out} is a file, not a folder")
        if not (self.data / "manifest.json").exists():
            raise BenchError(f"--data {self.data}: not a dataset folder (no manifest.json)")


def option_fields() -> list[tuple[Any, str, dict[str, Any]]]:
    """``(field, owner, metadata)`` for every ``mcloc-bench run`` option, in the order of the fields: ``owner`` is
    ``"run"`` for a :class:`BenchConfig` field, ``"search"`` for a :class:`SearchPlan` one and ``"limits"`` for a
    :class:`Sandbox` one (whose options take the place of the nested field)."""
    out: list[tuple[Any, str, dict[str, Any]]] = []
    for f in fields(BenchConfig):
        if f.name == "search":
            out += [(g, "search", SEARCH_HELP[g.name]) for g in fields(SearchPlan) if g.name in SEARCH_HELP]
        elif f.name == "limits":
            out += [(g, "limits", SANDBOX_HELP[g.name]) for g in fields(Sandbox)]
        elif "help" in f.metadata:
            out.append((f, "run", dict(f.metadata)))
    return out
