"""``mcloc-train``: train one of the paper's localizers on a dataset's train split (docs/models.md, section 4)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from mcloc.precision import CHOICES

from .presets import MODELS, PRESETS


def _fail(msg: str) -> None:
    click.echo(f"error: {msg}", err=True)
    sys.exit(2)


@click.group(invoke_without_command=True, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--model", default=None, type=click.Choice(MODELS), help="the model to train (required to train)")
@click.option("--preset", default="small", show_default=True, type=click.Choice(list(PRESETS)))
@click.option("--data", default="data", show_default=True, type=click.Path(path_type=Path),
              help="dataset folder made by mcloc-gen (its train split is used)")
@click.option("--out", default=None, type=click.Path(path_type=Path), help="run folder [default: runs/MODEL]")
@click.option("--iterations", default=10_000, show_default=True, type=int)
@click.option("--batch", default=36, show_default=True, type=int, help="global batch (split over torchrun processes)")
@click.option("--lr", default=5e-4, show_default=True, type=float)
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--context", default=20, show_default=True, type=int, help="context images per example")
@click.option("--context-min", default=None, type=int,
              help="draw the context size per iteration from [context-min, context] [default: context]")
@click.option("--anneal-iterations", default=0, show_default=True, type=int,
              help="iterations over which the output sigma anneals 1.5 -> 0.3 (0: 7.5% of --iterations, the "
                   "paper's 300K of 4M; a resumed run keeps its own)")
@click.option("--val-scenes", default=100, show_default=True, type=int, help="train scenes held back for validation")
@click.option("--val-every", default=500, show_default=True, type=int)
@click.option("--checkpoint-every", default=500, show_default=True, type=int)
@click.option("--log-every", default=10, show_default=True, type=int)
@click.option("--precision", default="auto", show_default=True, type=click.Choice(list(CHOICES)),
              help="auto: bf16 where the device computes it natively (CUDA, AMX, AVX-512 BF16), else fp32; "
                   "the run records the choice")
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda[:N]")
@click.option("--threads", default=0, show_default=True, type=int, help="PyTorch threads (0: its default)")
@click.option("--compile", "compile_", is_flag=True,
              help="torch.compile the training step (faster after a first compiling step; docs/models.md)")
@click.option("--resume", is_flag=True, help="continue OUT/last.pt bit for bit (--iterations may grow)")
@click.option("--no-progress", is_flag=True)
@click.pass_context
def main(ctx: click.Context, model: str | None, preset: str, data: Path, out: Path | None, iterations: int,
         batch: int, lr: float, seed: int,
         context: int, context_min: int | None, anneal_iterations: int, val_scenes: int, val_every: int, checkpoint_every: int,
         log_every: int, precision: str, device: str, threads: int, compile_: bool, resume: bool, no_progress: bool) -> None:
    """Train MODEL (gen, gen_att, disc, disc_att) and write OUT/last.pt, OUT/log.jsonl and OUT/config.json;
    the commands below bundle a trained run and draw the paper's figures from checkpoints."""
    from mcloc.errors import McLocError

    if ctx.invoked_subcommand is not None:
        return
    if model is None:
        _fail("--model is required to train (one of " + ", ".join(MODELS) + "); see mcloc-train --help")

    from mcloc.devices import check_device

    from .train import TrainConfig, train

    try:
        check_device(device)
    except McLocError as e:
        _fail(str(e))
    out = out or Path("runs") / model
    cfg = TrainConfig(model=model, preset=preset, data=str(data), out=str(out), iterations=iterations, batch=batch,
                      lr=lr, seed=seed, context=context, context_min=context_min or 0,
                      anneal_iterations=anneal_iterations,
                      val_scenes=val_scenes, val_every=val_every, checkpoint_every=checkpoint_every,
                      log_every=log_every, precision=precision, device=device, threads=threads,
                      compile=compile_)
    try:
        rec = train(cfg, resume=resume, progress=not no_progress)
    except McLocError as e:
        _fail(str(e))
    except KeyboardInterrupt:
        click.echo(f"interrupted; continue with the same command and --resume (from {out / 'last.pt'})", err=True)
        sys.exit(130)
    summary = ", ".join(f"{k} {v:.4g}" for k, v in rec.items() if k in ("loss", "val_loss"))
    click.echo(f"done: {out / 'last.pt'} at iteration {rec.get('iteration', iterations)}" +
               (f" ({summary})" if summary else ""))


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
    from mcloc.errors import McLocError
    from mcloc.files import check_output_file

    try:
        if png is not None:
            check_output_file(png, ".png")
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
    from .figures import samples_figure

    _run(samples_figure, _checkpoints(models, checkpoints, ("gen", "gen_att")), data, out, png=out, scenes=scenes, k=k)


@main.command("attention")
@_figure_options(("gen_att", "disc_att"), 2)
def attention_cmd(models: tuple[str, ...], checkpoints: tuple[Path, ...], data: Path, out: Path, scenes: int,
                  k: int) -> None:
    """The paper's Figure 5: attention summed over layers as red overlays on the context images."""
    from .figures import attention_figure

    _run(attention_figure, _checkpoints(models, checkpoints, ("gen_att", "disc_att")), data, out, png=out, scenes=scenes, k=k)


@main.command("curves")
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path, exists=True, file_okay=False))
@click.option("--out", required=True, type=click.Path(path_type=Path), help="PNG to write")
def curves_cmd(runs: tuple[Path, ...], out: Path) -> None:
    """Training curves (loss, validation loss, KL per layer or NLL per map) of run folders."""
    from .figures import curves_figure

    _run(curves_figure, list(runs), out, png=out)


@main.command("bundle")
@click.argument("run", type=click.Path(path_type=Path, exists=True, file_okay=False))
@click.option("--dataset-command", required=True, help="the mcloc-gen command that made the training data")
@click.option("--note", default=None, help="free text for the provenance card")
@click.option("--out", default=None, type=click.Path(path_type=Path),
              help="folder [default: the package's bundled weights folder]")
def bundle_cmd(run: Path, dataset_command: str, note: str | None, out: Path | None) -> None:
    """Write RUN's weights (float16, weights only) and a provenance card as a bundled checkpoint."""
    from .bundled import bundle

    _run(bundle, run, out, dataset_command, note)


if __name__ == "__main__":
    main()
