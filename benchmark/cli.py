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
import sys
from pathlib import Path

import click

from mcloc.errors import McLocError
from mcloc.progress import LazyBar
from mcloc.signals import stop_words


def _fail(msg: str) -> None:
    click.echo(f"mcloc-bench: error: {msg}", err=True)
    sys.exit(2)


def _contexts(s: str) -> tuple[int, ...]:
    items = [v.strip() for v in s.split(",")]
    if not all(v.lstrip("-").isdigit() for v in items):
        _fail(f"--contexts must be comma-separated integers with none left empty, got {s!r}")
    return tuple(int(v) for v in items)  # the harness checks that they are positive and distinct


def _config(s: str | None) -> dict:
    if not s:
        return {}
    def no_constant(c: str) -> None:
        raise ValueError(f"{c} is not a number JSON allows")

    from mcloc.files import loads_bounded, read_json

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


@main.command("run")
@click.option("--model", required=True, help="registered name, package.module:Class or path/to/file.py:Class")
@click.option("--data", type=click.Path(path_type=Path), default=Path("data"), show_default=True,
              help="dataset folder (mcloc-gen output)")
@click.option("--contexts", default="5,10,20", show_default=True, help="context sizes k")
@click.option("--episodes", type=int, default=None, help="first N test scenes per context size [default: all]")
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda[:N]")
@click.option("--checkpoint", type=click.Path(path_type=Path), default=None,
              help="trained weights [default: the checkpoint the model ships, if any]")
@click.option("--config", "config", default=None, help="JSON object (or @file.json) merged over the model's defaults")
@click.option("--out", type=click.Path(path_type=Path), default=Path("results"), show_default=True)
@click.option("--batch-size", type=int, default=None,
              help="episodes per localizer call [default: 16; for a generative model 1 on the CPU, 4 on a GPU]")
@click.option("--search", type=click.Choice(["refined", "full", "coarse"]), default="refined", show_default=True,
              help="grid search for generative models: refined gives the full search's maps within a measured "
                   "bound, scoring where the likelihood is too rough to interpolate: a seventh of the full search "
                   "on a smooth one, most of it on a rough one (docs/benchmark.md)")
@click.option("--workers", type=int, default=None,
              help="x, y search processes for a generative model, one thread each, beside one yaw search process "
                   "[default: one per core; 1 with --device cuda]")
@click.option("--seed", type=int, default=0, show_default=True, help="protocol seed (keep 0 to compare with others)")
@click.option("--figures", type=int, default=4, show_default=True, help="Figure-4 plots for the first N episodes")
@click.option("--no-cache", is_flag=True, help="decode frames every time instead of using the downscaled cache")
@click.option("--call-timeout", type=float, default=None,
              help="seconds one batch's plugin output may take; past it the run stops with the plugin's error "
                   "(rerun to resume) [default: no limit]")
@click.option("--backend", type=click.Choice(["local", "dask"]), default="local", show_default=True,
              help="dask: spread the batches over a Dask cluster's workers")
@click.option("--scheduler", default=None,
              help="Dask scheduler address for --backend dask [default: a LocalCluster on this machine]")
@click.option("--quiet", is_flag=True)
def run_cmd(model: str, data: Path, contexts: str, episodes: int | None, device: str, checkpoint: Path | None,
            config: str | None, out: Path, batch_size: int | None, search: str, workers: int | None, seed: int,
            figures: int, no_cache: bool, call_timeout: float | None, backend: str, scheduler: str | None,
            quiet: bool) -> None:
    """Score a localizer on the test split at each context size (the default command)."""

    from .harness import run

    progress = LazyBar("episode", quiet)

    try:
        path = run(model, data, out=out, contexts=_contexts(contexts), episodes=episodes, device=device,
                   checkpoint=checkpoint, config=_config(config), batch_size=batch_size, search=search, seed=seed,
                   figures=figures, use_cache=not no_cache, progress=progress, call_timeout=call_timeout,
                   workers=workers, backend=backend, scheduler=scheduler)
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
    from .registry import registered, resolve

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
def validate_cmd(model: str, config: str | None, device: str, quick: bool) -> None:
    """Run the conformance checks (benchmark.check_localizer) on a localizer."""
    from .checker import check_localizer
    from .registry import resolve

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
    from mcloc.files import write_text_atomic

    from .report import merge_tables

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
    from mcloc.files import claim_output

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
