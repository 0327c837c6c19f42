"""``mcloc-train``: train one of the paper's localizers on a dataset's train split (docs/models.md, section 4)."""

from __future__ import annotations

import sys
from dataclasses import fields
from pathlib import Path
from typing import Any, NoReturn

import click

from mcloc.devices import check_device
from mcloc.errors import McLocError
from mcloc.files import atomic_open, claim_figure, claim_output
from mcloc.memory import keep_freed_memory
from mcloc.precision import CHOICES as PRECISIONS
from mcloc.signals import stop_words
from mcloc.values import context_sizes

from .calibrate import calibrate, is_calibration
from .config import CHOICES, TrainConfig
from .presets import MODELS


def _fail(msg: str) -> NoReturn:
    click.echo(f"error: {msg}", err=True)
    sys.exit(2)


def _train_options(f: Any) -> Any:
    """One click option per :class:`~.config.TrainConfig` field that carries option metadata (its flag is the
    field's name with dashes, its default the field's), so the options cannot drift from the config."""
    for fld in reversed(fields(TrainConfig)):
        if "help" not in fld.metadata:
            continue
        flag, help_ = "--" + fld.name.replace("_", "-"), fld.metadata["help"] or None
        if fld.name == "model":
            f = click.option(flag, default=None, type=click.Choice(MODELS), help=help_)(f)
        elif fld.name == "compile":
            f = click.option(flag, "compile_", is_flag=True, help=help_)(f)
        elif fld.name == "out":
            f = click.option(flag, default=None, type=click.Path(path_type=Path), help=help_)(f)
        elif fld.default is None:   # decided by the run from its data (e.g. --val-scenes)
            f = click.option(flag, default=None, type=int, help=help_)(f)
        elif fld.name in CHOICES:
            f = click.option(flag, default=fld.default, show_default=True, type=click.Choice(list(CHOICES[fld.name])),
                             help=help_)(f)
        else:
            f = click.option(flag, default=fld.default, show_default=True, type=type(fld.default), help=help_)(f)
    return f


@click.group(invoke_without_command=True, context_settings={"help_option_names": ["-h", "--help"]})
@_train_options
@click.option("--resume", is_flag=True, help="continue OUT/last.pt bit for bit (--iterations may grow)")
@click.option("--no-progress", is_flag=True)
@click.pass_context
def main(ctx: click.Context, resume: bool, no_progress: bool, compile_: bool, **options: Any) -> None:
    """Train MODEL (gen, gen_att, disc, disc_att) and write OUT/last.pt, OUT/log.jsonl and OUT/config.json;
    the commands below bundle a trained run and draw the paper's figures from checkpoints."""
    if ctx.invoked_subcommand is not None:
        return
    model = options["model"]
    if model is None:
        _fail("--model is required to train (one of " + ", ".join(MODELS) + "); see mcloc-train --help")

    from .train import train  # imports torch: not at start-up (tests/test_startup.py)

    try:
        check_device(options["device"])
    except McLocError as e:
        _fail(str(e))
    out = options["out"] or Path("runs") / model
    cfg = TrainConfig(**{**options, "data": str(options["data"]), "out": str(out), "compile": compile_})
    try:
        rec = train(cfg, resume=resume, progress=not no_progress)
    except McLocError as e:
        _fail(str(e))
    except KeyboardInterrupt as e:
        at = getattr(e, "iteration", None)
        saved = f" (checkpoint written at iteration {at})" if at is not None else ""
        word, code = stop_words()
        click.echo(f"mcloc-train: {word}{saved}; continue with the same command and --resume (from "
                   f"{out / 'last.pt'})", err=True)
        sys.exit(code)
    summary = ", ".join(f"{k} {v:.4g}" for k, v in rec.items() if k in ("loss", "val_loss"))
    click.echo(f"done: {out / 'last.pt'} at iteration {rec.get('iteration', cfg.iterations)}" +
               (f" ({summary})" if summary else ""))


def parse_contexts(text: str, flag: str = "--contexts") -> tuple[int, ...]:
    """Comma-separated positive, distinct context sizes; anything else is one line and exit 2."""
    try:
        return context_sizes(text, flag)
    except ValueError as e:
        _fail(str(e))


def _checkpoints(models: tuple[str, ...], checkpoints: tuple[Path, ...], allowed: tuple[str, ...]) -> dict[str, Path | None]:
    for m in models:
        if m not in allowed:
            _fail(f"--model {m}: this figure is drawn for {', '.join(allowed)}")
    if checkpoints and len(checkpoints) != len(models):
        _fail(f"give one --checkpoint per --model ({len(models)} models, {len(checkpoints)} checkpoints), "
              "or none to use the bundled ones")
    return {m: (checkpoints[i] if checkpoints else None) for i, m in enumerate(models)}


def _run(fn: Any, *args: Any, png: Path | None = None, **kw: Any) -> None:
    """``fn(*args, **kw)``, its McLocError as one line; ``png``: the figure it writes, checked before any work."""
    try:
        if png is not None:
            claim_figure(png)
        click.echo(f"wrote {fn(*args, **kw)}")
    except McLocError as e:
        _fail(str(e))


def _figure_options(models: tuple[str, ...], scenes: int) -> Any:
    """The options the checkpoint figures share: models (default ``models``), checkpoints, data, out, scenes, k."""
    opts = [click.option("--model", "models", multiple=True, default=models, show_default=True),
            click.option("--checkpoint", "checkpoints", multiple=True, type=click.Path(path_type=Path),
                         help="one per --model, in order [default: the bundled checkpoints]"),
            click.option("--data", default="data", show_default=True, type=click.Path(path_type=Path),
                         help="dataset folder (its test split)"),
            click.option("--out", required=True, type=click.Path(path_type=Path), help="PNG to write"),
            click.option("--scenes", default=scenes, show_default=True, type=int),
            click.option("--k", default=20, show_default=True, type=int, help="context size")]

    def apply(f: Any) -> Any:
        for o in reversed(opts):
            f = o(f)
        return f
    return apply


@main.command("sample")
@_figure_options(("gen", "gen_att"), 4)
def sample_cmd(models: tuple[str, ...], checkpoints: tuple[Path, ...], data: Path, out: Path, scenes: int,
               k: int) -> None:
    """The paper's Figure 3: views the generative models draw at held-out poses, beside the truth."""
    from .figures import samples_figure  # imports torch: not at start-up (tests/test_startup.py)

    _run(samples_figure, _checkpoints(models, checkpoints, ("gen", "gen_att")), data, out, png=out, scenes=scenes, k=k)


@main.command("attention")
@_figure_options(("gen_att", "disc_att"), 2)
def attention_cmd(models: tuple[str, ...], checkpoints: tuple[Path, ...], data: Path, out: Path, scenes: int,
                  k: int) -> None:
    """The paper's Figure 5: attention summed over layers as red overlays on the context images."""
    from .figures import attention_figure  # imports torch: not at start-up (tests/test_startup.py)

    _run(attention_figure, _checkpoints(models, checkpoints, ("gen_att", "disc_att")), data, out, png=out, scenes=scenes, k=k)


@main.command("curves")
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path, exists=True, file_okay=False))
@click.option("--out", required=True, type=click.Path(path_type=Path), help="PNG to write")
def curves_cmd(runs: tuple[Path, ...], out: Path) -> None:
    """Training curves (loss, validation loss, KL per layer or NLL per map) of run folders."""
    from .figures import curves_figure  # imports torch: not at start-up (tests/test_startup.py)

    _run(curves_figure, list(runs), out, png=out)


@main.command("bundle")
@click.argument("run", type=click.Path(path_type=Path, exists=True, file_okay=False))
@click.option("--dataset-command", required=True, help="the mcloc-gen command that made the training data")
@click.option("--note", default=None, help="free text for the provenance card")
@click.option("--out", default=Path("bundles"), show_default=True, type=click.Path(path_type=Path),
              help="folder to write MODEL-PRESET.pt and .json into (the package ships baselines/gqn/weights)")
@click.option("--force", is_flag=True, help="replace a bundle of the same model and preset already in --out")
@click.option("--calibration", default=None, type=click.Path(path_type=Path, exists=True, dir_okay=False),
              help="JSON from `mcloc-train calibrate RUN/last.pt`: the bundle carries its temperatures")
def bundle_cmd(run: Path, dataset_command: str, note: str | None, out: Path, force: bool,
               calibration: Path | None) -> None:
    """Write RUN's weights (float16, weights only) and a provenance card as a bundled checkpoint."""
    from .bundled import bundle  # imports torch: not at start-up (tests/test_startup.py)

    _run(bundle, run, out, dataset_command, note, calibration, force=force)


@main.command("calibrate")
@click.argument("checkpoint", type=click.Path(path_type=Path))
@click.option("--data", default=None, type=click.Path(path_type=Path),
              help="the dataset the run trained on [default: the one its config names]")
@click.option("--episodes", default=30, show_default=True, type=click.IntRange(1),
              help="validation episodes per context size")
@click.option("--contexts", default="5,10,20", show_default=True, help="context sizes to fit a temperature for")
@click.option("--precision", default="auto", show_default=True, type=click.Choice(PRECISIONS))
@click.option("--threads", default=0, show_default=True, type=click.IntRange(0), help="PyTorch threads (0: its default)")
@click.option("--out", required=True, type=click.Path(path_type=Path), help="JSON to write")
def calibrate_cmd(checkpoint: Path, data: Path | None, episodes: int, contexts: str, precision: str, threads: int,
                  out: Path) -> None:
    """Fit a generative CHECKPOINT's likelihood temperature per context size on its run's validation scenes
    (the coarse search; docs/models.md, section 3); `bundle --calibration OUT` ships it."""
    import json

    ks = parse_contexts(contexts)
    try:
        claim_output(out, is_calibration, "a calibration that mcloc-train calibrate wrote", suffix=".json")
        if threads:
            import torch

            torch.set_num_threads(threads)
        keep_freed_memory()  # the search's large temporaries stay mapped, as in the benchmark's processes

        result = calibrate(checkpoint, data, episodes, ks, precision)
    except McLocError as e:
        _fail(str(e))
    try:
        with atomic_open(out, "w") as f:
            f.write(json.dumps(result, indent=1) + "\n")
    except OSError as e:
        _fail(f"--out {out}: cannot write the calibration ({e.strerror or e})")
    for k, t in result["temperature"].items():
        one, at = result["per_k"][k]["at_1"], result["per_k"][k]["at_fit"]
        click.echo(f"k = {k}: temperature {t:.3g}; xy_logp {one['xy_logp']:.2f} -> {at['xy_logp']:.2f}, "
                   f"yaw_logp {one['yaw_logp']:.2f} -> {at['yaw_logp']:.2f} ({at['episodes']} episodes)")
    click.echo(f"wrote {out}")


if __name__ == "__main__":
    main()
