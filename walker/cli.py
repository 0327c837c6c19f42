"""``mcloc-gen``: generate the random-walk dataset, look at it, check it. A thin wrapper over the library.

Examples::

    mcloc-gen --scenes 6000 --out data/                    # the paper's dataset, all cores
    mcloc-gen --scenes 200 --out data/small --workers 2 --size 64
    mcloc-gen --scenes 6000 --out data/ --backend dask --scheduler tcp://host:8786
    mcloc-gen preview --data data/ --split test --scene 3 --out scene3.png
    mcloc-gen verify --data data/
    mcloc-gen export-gqn --data data/ --out data-gqn/ --size 64
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import click

from worldgen.config import ConfigError

from .config import GenConfig
from .progress import LazyBar


def _fail(msg: str) -> None:
    click.echo(f"mcloc-gen: error: {msg}", err=True)
    sys.exit(2)


@click.group(invoke_without_command=True, epilog=__doc__.split("Examples::", 1)[1].replace("\n    ", "\n\b\n    ", 1))
@click.option("--scenes", type=int, help="number of sequences (the paper: 6000)")
@click.option("--out", type=click.Path(path_type=Path), help="output folder")
@click.option("--seed", type=int, default=0, show_default=True, help="master seed")
@click.option("--size", type=int, default=128, show_default=True, help="image size in pixels (square)")
@click.option("--frames", type=int, default=100, show_default=True, help="frames per sequence")
@click.option("--workers", type=int, default=None, help="worker processes  [default: all cores]")
@click.option("--test-fraction", type=float, default=1 / 6, show_default="1/6",
              help="fraction of scenes held out as the test split (the last ones)")
@click.option("--shard-size", type=int, default=100, show_default=True, help="scenes per HDF5 shard")
@click.option("--compression", type=click.Choice(["gzip", "none"]), default="gzip", show_default=True)
@click.option("--config", "config_json", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="JSON file with further GenConfig fields (world, render, physics, policy, prune)")
@click.option("--backend", type=click.Choice(["local", "dask"]), default="local", show_default=True)
@click.option("--scheduler", default=None, help="Dask scheduler address for --backend dask")
@click.option("--quiet", is_flag=True, help="no progress bar")
@click.pass_context
def main(ctx: click.Context, scenes: int | None, out: Path | None, seed: int, size: int, frames: int,
         workers: int | None, test_fraction: float, shard_size: int, compression: str, config_json: Path | None,
         backend: str, scheduler: str | None, quiet: bool) -> None:
    """Generate the blind random-walk localization dataset into HDF5 shards (resumable, deterministic)."""
    if ctx.invoked_subcommand is not None:
        return
    if scenes is None or out is None:
        _fail("--scenes and --out are required (see mcloc-gen --help)")
    from .generate import GenError, generate
    from .shards import ShardError

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        extra = json.loads(config_json.read_text()) if config_json else {}
        if not isinstance(extra, dict):
            raise ConfigError("--config must hold a JSON object")
        policy = {**extra.pop("policy", {}), "frames": frames}
        cfg = GenConfig.from_dict({**extra, "scenes": scenes, "seed": seed, "size": size, "test_fraction": test_fraction,
                                   "shard_size": shard_size, "compression": compression, "policy": policy})
    except (ConfigError, json.JSONDecodeError, TypeError) as e:
        _fail(str(e))
    progress = LazyBar("frame", quiet)

    try:
        summary = generate(cfg, out, workers=workers, backend=backend, scheduler=scheduler, progress=progress)
    except (GenError, ShardError) as e:
        progress.close()
        _fail(str(e))
    progress.close()
    click.echo(summary.text())


@main.command("preview")
@click.option("--data", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--split", type=click.Choice(["train", "test"]), default="train", show_default=True)
@click.option("--scene", type=int, default=0, show_default=True, help="scene number within the split")
@click.option("--frames", type=int, default=20, show_default=True, help="frames to show")
@click.option("--out", type=click.Path(path_type=Path), default=Path("preview.png"), show_default=True)
def preview_cmd(data: Path, split: str, scene: int, frames: int, out: Path) -> None:
    """Write a PNG of one sequence's frames beside a top-down map of its trajectory."""
    from .preview import preview
    from .shards import ShardError

    try:
        click.echo(preview(data, out, split=split, scene=scene, frames=frames))
    except (ShardError, IndexError) as e:
        _fail(str(e))


@main.command("export-gqn")
@click.option("--data", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--out", required=True, type=click.Path(path_type=Path))
@click.option("--size", type=int, default=64, show_default=True, help="frame size (must divide the dataset's)")
@click.option("--batch", type=int, default=32, show_default=True, help="scenes per .pt.gz file")
@click.option("--raw", is_flag=True, help="raw block coordinates instead of the normalized positions")
def export_gqn_cmd(data: Path, out: Path, size: int, batch: int, raw: bool) -> None:
    """Export frames and cameras (x, y, z, yaw, pitch in radians) in the PyTorch GQN .pt.gz layout."""
    from .export_gqn import export_gqn
    from .shards import ShardError

    if batch < 1 or size < 1:
        _fail("--batch and --size must be >= 1")
    try:
        files = export_gqn(data, out, size=size, batch=batch, raw=raw)
    except (ShardError, ValueError) as e:
        _fail(str(e))
    click.echo(f"wrote {len(files)} files under {out}")


@main.command("verify")
@click.option("--data", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path))
def verify_cmd(data: Path) -> None:
    """Check every shard of a dataset against the manifest's checksums."""
    from .reader import WalkDataset
    from .shards import ShardError

    try:
        ds = WalkDataset(data, verify=True)
    except ShardError as e:
        _fail(str(e))
    s = ds.summary()
    click.echo(f"ok: {s['scenes']} scenes ({s['splits']}), {s['frames']} frames, {s['bytes'] / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
