"""Each choice list has one source, which the command-line tools read and the docs describe in full: a choice
added to a list and not documented, or a list written out again in a command's options, fails here."""

from __future__ import annotations

import re
from pathlib import Path

import click

from baselines.gqn.cli import main as train_main
from baselines.gqn.presets import PRESETS as MODEL_PRESETS
from benchmark.cli import main as bench_main
from benchmark.search import DEFAULT_MODE, MODES, SearchPlan
from mcloc.dask_client import BACKENDS
from mcloc.precision import CHOICES as PRECISIONS
from walker.cli import main as gen_main
from walker.presets import PRESETS as DATA_PRESETS

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _choices(cmd: click.Command, flag: str) -> tuple[str, ...]:
    opt = next(p for p in cmd.params if f"--{flag}" in getattr(p, "opts", ()))
    assert isinstance(opt.type, click.Choice), flag
    return tuple(opt.type.choices)


def _named_in(doc: str, names: tuple[str, ...] | list[str]) -> list[str]:
    text = (DOCS / doc).read_text()
    return [n for n in names if not re.search(rf"`{re.escape(n)}`", text)]


def test_the_commands_offer_exactly_the_lists() -> None:
    run = bench_main.commands["run"]
    assert _choices(run, "search") == MODES and _choices(run, "backend") == BACKENDS
    assert _choices(gen_main, "preset") == tuple(DATA_PRESETS) and _choices(gen_main, "backend") == BACKENDS
    assert _choices(train_main, "precision") == PRECISIONS
    assert _choices(train_main.commands["calibrate"], "precision") == PRECISIONS
    assert _choices(train_main, "preset") == tuple(MODEL_PRESETS)


def test_one_default_search_mode() -> None:
    run = bench_main.commands["run"]
    search = next(p for p in run.params if "--search" in p.opts)
    assert search.default == DEFAULT_MODE == SearchPlan().mode == MODES[0]


def test_the_docs_describe_every_choice() -> None:
    assert _named_in("benchmark.md", MODES) == []
    assert _named_in("models.md", PRECISIONS) == []
    assert _named_in("dataset.md", list(DATA_PRESETS)) == []
    assert _named_in("models.md", list(MODEL_PRESETS)) == []
