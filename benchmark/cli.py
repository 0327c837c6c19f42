"""``mcloc-bench``: run the localization benchmark, list and validate localizers, merge result tables.

\b
Examples:
  mcloc-bench --model nearest_image                      # = run: data/ in, results/ out
  mcloc-bench ls
  mcloc-bench validate --model nearest_image
  mcloc-bench validate --model nearest_view --quick
  mcloc-bench run --model nearest_image --data data/ --contexts 5,10,20 --out results/
  mcloc-bench run --model nearest_view --data data/ --search coarse --episodes 100
  mcloc-bench run --model gen_att --backend dask --scheduler tcp://host:8786
  mcloc-bench run --model my_pkg.loc:MyLocalizer --data data/ --config '{"temperature": 0.1}'
  mcloc-bench run --model ./my_localizer.py:MyLocalizer --data data/
  mcloc-bench table results/*/results.json
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

import click

from mcloc.errors import McLocError
from mcloc.files import claim_output, loads_bounded, read_json, write_text_atomic
from mcloc.progress import LazyBar
from mcloc.signals import stop_words
from mcloc.values import context_sizes

from .checker import check_localizer
from .config import SEARCH_CHOICES, BenchConfig, option_fields
from .harness import run
from .registry import absolute, registered, resolve
from .report import merge_tables
from .sandbox import Sandbox, check_available, plugin_paths, run_command
from .search import SearchPlan


def _fail(msg: str) -> NoReturn:
    click.echo(f"mcloc-bench: error: {msg}", err=True)
    sys.exit(2)


def _contexts(s: str) -> tuple[int, ...]:
    try:
        return context_sizes(s)
    except ValueError as e:
        _fail(str(e))


def _config(s: str | None) -> dict:
    if not s:
        return {}
    def no_constant(c: str) -> None:
        raise ValueError(f"{c} is not a number JSON allows")

    try:
        if s.startswith("@"):
            v = read_json(s[1:], "--config", parse_constant=no_constant)
        else:
            v = loads_bounded(s, "--config", parse_constant=no_constant)
    except McLocError as e:
        _fail(str(e))
    if not isinstance(v, dict):
        _fail("--config must be a JSON object (or @file.json)")
    return v


class _RunByDefault(click.Group):
    """``mcloc-bench --model X ...`` without a subcommand means ``mcloc-bench run --model X ...``."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


@click.group(cls=_RunByDefault, help=__doc__)
def main() -> None:
    pass


def _run_options(f: Any) -> Any:
    """One click option per :class:`~benchmark.config.BenchConfig` (and nested search plan) field that carries
    option metadata: its flag is the field's name with dashes unless the metadata names one, its default the
    field's, so the options cannot drift from the config."""
    for fld, owner, meta in reversed(option_fields()):
        flag = meta["flag"] or "--" + fld.name.replace("_", "-")
        name = f"{owner}__{fld.name}"
        help_ = meta["help"]
        choices = (SEARCH_CHOICES if owner == "search" else BenchConfig.CHOICES).get(fld.name)
        if fld.name == "model":
            f = click.option(flag, name, required=True, help=help_)(f)
        elif fld.type == "bool":  # a flag: --sandbox switches on, --no-cache off
            f = click.option(flag, name, is_flag=True, help=help_)(f)
        elif fld.name == "contexts":
            f = click.option(flag, name, default=",".join(map(str, fld.default)), show_default=True, help=help_)(f)
        elif fld.name == "config":
            f = click.option(flag, name, default=None, help=help_)(f)
        elif fld.type.startswith("Path"):
            show = fld.default is not None
            f = click.option(flag, name, type=click.Path(path_type=Path), default=fld.default, show_default=show,
                             help=help_)(f)
        elif choices is not None:
            f = click.option(flag, name, type=click.Choice(list(choices)), default=fld.default, show_default=True,
                             help=help_)(f)
        else:
            kind = {"int | None": int, "float | None": float, "str | None": str, "int": int, "str": str}[fld.type]
            show = fld.default is not None
            f = click.option(flag, name, type=kind, default=fld.default, show_default=show, help=help_)(f)
    return f


@main.command("run")
@_run_options
@click.option("--quiet", is_flag=True)
def run_cmd(quiet: bool, **options: Any) -> None:
    """Score a localizer on the test split at each context size (the default command)."""
    parts: dict[str, dict[str, Any]] = {"run": {}, "search": {}, "limits": {}}
    for key, v in options.items():
        owner, name = key.split("__", 1)
        parts[owner][name] = v
    run_opts = parts["run"]
    run_opts["use_cache"] = not run_opts["use_cache"]  # the option is --no-cache
    run_opts["contexts"] = _contexts(run_opts["contexts"])
    run_opts["config"] = _config(run_opts["config"])
    progress = LazyBar("episode", quiet)
    try:
        path = run(BenchConfig(**run_opts, search=SearchPlan(**parts["search"]), limits=Sandbox(**parts["limits"])),
                   progress)
    except McLocError as e:
        progress.close()
        _fail(str(e))
    except KeyboardInterrupt as e:  # harness.Interrupted: says where the scored episodes are
        progress.close()
        word, code = stop_words()
        click.echo(f"mcloc-bench: {e or word + ': rerun the same command to resume'}", err=True)
        sys.exit(code)
    progress.close()
    click.echo((path.parent / "table.md").read_text())
    click.echo(f"results: {path}")


@main.command("ls")
def ls_cmd() -> None:
    """List registered localizers (entry-point group mcloc.localizers)."""
    for name, targets in registered().items():
        if len(targets) > 1:
            click.echo(f"{name:16s} {'(conflict)':15s} {' | '.join(targets)}  registered by more than one package")
            continue
        try:
            cls = resolve(name)
            click.echo(f"{name:16s} {cls.kind:15s} {targets[0]}  defaults={json.dumps(cls.default_config)}")
        except McLocError as e:
            click.echo(f"{name:16s} {'(broken)':15s} {targets[0]}  {e}")


@main.command("validate")
@click.option("--model", required=True)
@click.option("--config", "config", default=None)
@click.option("--device", default="cpu", show_default=True)
@click.option("--quick", is_flag=True, help="only the cheap checks (one small coarse-search batch), for big models")
@click.option("--sandbox", is_flag=True, help="run the checks, and so the plugin's code, in the sandbox that "
              "mcloc-bench run --sandbox uses")
def validate_cmd(model: str, config: str | None, device: str, quick: bool, sandbox: bool) -> None:
    """Run the conformance checks (benchmark.check_localizer) on a localizer."""
    if sandbox:
        box = Sandbox()
        target = absolute(model)
        cmd = [sys.executable, "-m", "benchmark.cli", "validate", "--model", target, "--config",
               json.dumps(_config(config)), "--device", device, *(["--quick"] if quick else [])]
        path = os.pathsep.join(p for p in sys.path if p)
        try:
            check_available(box)
            sys.exit(run_command(box, cmd, plugin_paths(target, None), {"PYTHONPATH": path}, device))
        except McLocError as e:
            _fail(str(e))
    try:
        rep = check_localizer(resolve(model), config=_config(config), device=device, quick=quick)
    except McLocError as e:
        _fail(str(e))
    skipped = f"; skipped: {', '.join(rep['skipped'])}" if rep["skipped"] else ""
    click.echo(f"ok: {rep['name']} ({rep['kind']}), maps {', '.join(rep['components'])}; "
               f"checks: {', '.join(rep['checks'])}{skipped}")


@main.command("table")
@click.argument("results", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=None, help="also write the Markdown here")
@click.option("--allow-mixed", is_flag=True, help="merge runs of different protocols, data, seeds, episode counts "
              "or search modes (each row says how it differs)")
def table_cmd(results: tuple[Path, ...], out: Path | None, allow_mixed: bool) -> None:
    """Merge results.json files into the paper's Table 1 layout (rows models, columns context sizes)."""
    seen = [p.resolve() for p in results]
    twice = next((p for p, r in zip(results, seen, strict=True) if seen.count(r) > 1), None)
    if twice is not None:
        _fail(f"{twice} is given twice; each results file is one row")
    if out is not None:
        _check_table_out(out, results)
    try:
        text = merge_tables(list(results), allow_mixed=allow_mixed)
    except McLocError as e:
        _fail(str(e))
    click.echo(text)
    if out:
        try:
            write_text_atomic(out, text + "\n")
        except OSError as e:
            _fail(f"--out {out}: cannot write the table ({e.strerror or e})")


def _check_table_out(out: Path, inputs: tuple[Path, ...]) -> None:
    """The output rule (:func:`mcloc.files.claim_output`) for the table: a new file, or a table written before."""
    if out.resolve() in {p.resolve() for p in inputs}:
        _fail(f"--out {out} is one of the results files being merged; write the table elsewhere")
    if not out.parent.is_dir():
        _fail(f"--out {out}: the folder {out.parent} does not exist")
    try:
        claim_output(out, is_table, "a table that mcloc-bench wrote")
    except McLocError as e:
        _fail(str(e))


def is_table(path: Path) -> bool:
    """Whether ``path`` holds a table :func:`benchmark.report.merge_tables` wrote: it opens with a metric heading
    and the model column."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096).decode(errors="replace").splitlines()
    except OSError:
        return False
    return len(head) >= 3 and head[0].startswith("### ") and head[2].startswith("| model |")


if __name__ == "__main__":
    main()
