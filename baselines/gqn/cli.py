"""``mcloc-train``: train one of the paper's localizers on a dataset's train split (docs/training.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from .presets import MODELS, PRESETS


def _fail(msg: str) -> None:
    click.echo(f"error: {msg}", err=True)
    sys.exit(2)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--model", required=True, type=click.Choice(MODELS))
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
@click.option("--val-scenes", default=100, show_default=True, type=int, help="train scenes held back for validation")
@click.option("--val-every", default=500, show_default=True, type=int)
@click.option("--checkpoint-every", default=500, show_default=True, type=int)
@click.option("--log-every", default=10, show_default=True, type=int)
@click.option("--precision", default="bf16", show_default=True, type=click.Choice(["bf16", "fp32"]))
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda[:N]")
@click.option("--threads", default=0, show_default=True, type=int, help="PyTorch threads (0: its default)")
@click.option("--resume", is_flag=True, help="continue OUT/last.pt bit for bit (--iterations may grow)")
@click.option("--no-progress", is_flag=True)
def main(model: str, preset: str, data: Path, out: Path | None, iterations: int, batch: int, lr: float, seed: int,
         context: int, context_min: int | None, val_scenes: int, val_every: int, checkpoint_every: int,
         log_every: int, precision: str, device: str, threads: int, resume: bool, no_progress: bool) -> None:
    """Train MODEL (gen, gen_att, disc, disc_att) and write OUT/last.pt, OUT/log.jsonl and OUT/config.json."""
    from mcloc.errors import McLocError

    from .train import TrainConfig, train

    base, _, index = device.partition(":")
    if base not in ("cpu", "cuda") or (base == "cpu" and index) or (index and not index.isdigit()):
        _fail(f"--device must be cpu or cuda[:N], got {device!r}")
    if base == "cuda":
        import torch

        if not torch.cuda.is_available():
            _fail(f"--device {device}: no CUDA device is available here")
    if threads < 0:
        _fail(f"--threads must be >= 0, got {threads}")
    out = out or Path("runs") / model
    cfg = TrainConfig(model=model, preset=preset, data=str(data), out=str(out), iterations=iterations, batch=batch,
                      lr=lr, seed=seed, context=context, context_min=context_min or 0,
                      val_scenes=val_scenes, val_every=val_every, checkpoint_every=checkpoint_every,
                      log_every=log_every, precision=precision, device=device, threads=threads)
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


if __name__ == "__main__":
    main()
