"""``mcloc-gen``: generate the random-walk dataset, look at it, check it. A thin wrapper over the library.

Examples::

    mcloc-gen --scenes 6000                                # the paper's dataset into data/, all cores
    mcloc-gen --scenes 200 --out data/small --workers 2 --size 64
    mcloc-gen --scenes 6000 --out data/ --backend dask --scheduler tcp://host:8786
    mcloc-gen preview --data data/ --split test --scene 3 --out scene3.png
    mcloc-gen verify --data data/
    mcloc-gen export-gqn --data data/ --out data-gqn/ --size 64
"""

from __future__ import annotations

import logging
import os
import secrets
import sys
from pathlib import Path
from typing import Any

import click

from mcloc.dask_client import BACKENDS, check_scheduler_address
from mcloc.errors import McLocError
from mcloc.files import read_bounded, read_json
from mcloc.progress import LazyBar
from mcloc.signals import raise_stop, stop_words, stops_handled
from mcloc.values import is_digits
from worldgen.config import ConfigError

from .checks import dataset_fingerprint
from .config import COMPRESSIONS, GenConfig
from .content import diff, shard_content
from .generate import generate
from .presets import PRESETS, merge
from .preview import preview
from .reader import WalkDataset
from .shards import content_fingerprint


def _fail(msg: str) -> None:
    click.echo(f"mcloc-gen: error: {msg}", err=True)
    sys.exit(2)


# flag -> config key path; flags default to unset so that a --config file's values are not overridden
FLAGS = {"--scenes": ("scenes",), "--seed": ("seed",), "--size": ("size",), "--frames": ("policy", "frames"),
         "--test-fraction": ("test_fraction",), "--shard-size": ("shard_size",), "--compression": ("compression",)}


def read_seed_file(path: Path) -> int:
    """The seed in ``path``; a missing file is made first, holding a fresh seed from the system's random source
    (readable by its owner only). Nothing prints the seed."""
    if not path.exists():
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except OSError as e:
            raise McLocError(f"--seed-file {path}: cannot create it ({e.strerror or e})") from None
        with os.fdopen(fd, "w") as f:
            f.write(f"{secrets.randbits(63)}\n")
        click.echo(f"mcloc-gen: wrote a new secret seed to {path}; keep it private (it regenerates the split)", err=True)
    try:
        text = read_bounded(path, 4096, "--seed-file").decode().strip()
    except UnicodeDecodeError:
        text = ""
    if not is_digits(text) or not 0 <= int(text) < 2**63:
        raise McLocError(f"--seed-file {path} does not hold a seed (one integer in [0, 2^63))")
    return int(text)


def _config_layers(preset_name: str, config_json: Path | None, flags: dict[str, Any]) -> tuple[dict, dict[str, str]]:
    """The merged config (preset < file < flags) and, per top-level or nested key, where its value came from."""
    if config_json:
        try:
            file_layer = read_json(config_json, "--config")
        except McLocError as e:
            raise ConfigError(str(e)) from None
        if not isinstance(file_layer, dict):
            raise ConfigError(f"--config {config_json} must hold a JSON object, got {type(file_layer).__name__}")
    else:
        file_layer = {}
    flag_layer: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for layer, label in ((PRESETS[preset_name], f"preset {preset_name!r}"), (file_layer, f"--config {config_json}")):
        for k, v in layer.items():
            if isinstance(v, dict):
                for kk in v:
                    sources[f"{k}.{kk}"] = f"config key '{k}.{kk}' ({label})"
            sources[k] = f"config key '{k}' ({label})"
    for flag, path in FLAGS.items():
        v = flags.get(flag)
        if v is None:
            continue
        d = flag_layer
        for part in path[:-1]:
            d = d.setdefault(part, {})
        d[path[-1]] = v
        sources[".".join(path)] = flag
    return merge(PRESETS[preset_name], file_layer, flag_layer), sources


def _explain(e: ConfigError, sources: dict[str, str]) -> str:
    key = getattr(e, "key", None)
    if key and key in sources:
        return f"{sources[key]}: {e}"
    return str(e)


@click.group(invoke_without_command=True, epilog=__doc__.split("Examples::", 1)[1].replace("\n    ", "\n\b\n    ", 1))
@click.option("--scenes", type=int, default=None, help="number of sequences  [preset paper: 6000]")
@click.option("--out", type=click.Path(path_type=Path), default=Path("data"), show_default=True,
              help="output folder (mcloc-bench and mcloc-train read data/ by default)")
@click.option("--preset", "preset_name", type=click.Choice(list(PRESETS)), default="paper", show_default=True,
              help="named base configuration (walker.presets); --config and flags override it")
@click.option("--seed", type=int, default=None, help="master seed  [default: 0]")
@click.option("--seed-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="read the master seed from FILE (made with a fresh random seed if it does not exist) and record "
                   "only a commitment to it: a hidden test split (docs/plugins.md, Submitting)")
@click.option("--size", type=int, default=None, help="image size in pixels (square)  [paper: 128]")
@click.option("--frames", type=int, default=None, help="frames per sequence  [paper: 100]")
@click.option("--workers", type=int, default=None, help="worker processes  [default: all cores]")
@click.option("--test-fraction", type=float, default=None,
              help="fraction of scenes held out as the test split (the last ones)  [paper: 1/6]")
@click.option("--shard-size", type=int, default=None, help="scenes per HDF5 shard  [default: 100]")
@click.option("--compression", type=click.Choice(COMPRESSIONS), default=None, help="[default: gzip]")
@click.option("--config", "config_json", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="JSON file of GenConfig fields (scenes, seed, size, world, render, physics, policy, prune)")
@click.option("--backend", type=click.Choice(BACKENDS), default="local", show_default=True)
@click.option("--scheduler", default=None, help="Dask scheduler address for --backend dask")
@click.option("--quiet", is_flag=True, help="no progress bar")
@click.pass_context
def main(ctx: click.Context, scenes: int | None, out: Path, preset_name: str, seed: int | None, seed_file: Path | None,
         size: int | None,
         frames: int | None, workers: int | None, test_fraction: float | None, shard_size: int | None,
         compression: str | None, config_json: Path | None, backend: str, scheduler: str | None, quiet: bool) -> None:
    """Generate the blind random-walk localization dataset into HDF5 shards (resumable, deterministic).

    Values merge in the order preset < --config file < flags; the manifest records the result."""
    if ctx.invoked_subcommand is not None:
        return

    if backend == "dask" and workers is not None:
        _fail("--workers has no effect with --backend dask (the cluster's workers do the work): drop it")
    if scheduler is not None:
        try:
            check_scheduler_address(scheduler, ConfigError)
        except ConfigError as e:
            _fail(str(e))
    if seed_file is not None:
        if seed is not None:
            _fail("--seed and --seed-file both give the seed: pass one")
        try:
            seed = read_seed_file(seed_file)
        except McLocError as e:
            _fail(str(e))
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    flags = {"--scenes": scenes, "--seed": seed, "--size": size, "--frames": frames, "--test-fraction": test_fraction,
             "--shard-size": shard_size, "--compression": compression}
    sources: dict[str, str] = {}
    try:
        merged, sources = _config_layers(preset_name, config_json, flags)
        if seed_file is not None and "seed" in sources and sources["seed"] != "--seed":
            raise ConfigError(f"--seed-file and {sources['seed']} both give the seed: drop one")
        cfg = GenConfig.from_dict(merged)
    except ConfigError as e:
        _fail(_explain(e, sources))
    if not quiet:
        click.echo(f"mcloc-gen: {cfg.scenes} scenes of {cfg.frames} frames at {cfg.size} x {cfg.size} into {out}/",
                   err=True)
    progress = LazyBar("frame", quiet)

    try:
        with stops_handled(raise_stop, only_over_default=True):  # SIGTERM too, as Ctrl-C
            summary = generate(cfg, out, workers=workers, backend=backend, scheduler=scheduler, progress=progress,
                               hide_seed=seed_file is not None)
    except McLocError as e:
        progress.close()
        _fail(str(e))
    except KeyboardInterrupt:
        progress.close()
        word, code = stop_words()
        click.echo(f"mcloc-gen: {word}: the scenes finished so far are kept in {out / '.work'}; rerun the same "
                   "command to resume", err=True)
        sys.exit(code)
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
    try:
        click.echo(preview(data, out, split=split, scene=scene, frames=frames))
    except McLocError as e:
        _fail(str(e))


@main.command("export-gqn")
@click.option("--data", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--out", required=True, type=click.Path(path_type=Path))
@click.option("--size", type=int, default=64, show_default=True, help="frame size (must divide the dataset's)")
@click.option("--batch", type=int, default=32, show_default=True, help="scenes per .pt.gz file")
@click.option("--raw", is_flag=True, help="raw block coordinates instead of the normalized positions")
def export_gqn_cmd(data: Path, out: Path, size: int, batch: int, raw: bool) -> None:
    """Export frames and cameras (x, y, z, yaw, pitch in radians) in the PyTorch GQN .pt.gz layout."""
    from .export_gqn import export_gqn  # imports torch: not at start-up (tests/test_startup.py)

    if batch < 1 or size < 1:
        _fail("--batch and --size must be >= 1")
    try:
        files = export_gqn(data, out, size=size, batch=batch, raw=raw)
    except McLocError as e:
        _fail(str(e))
    click.echo(f"wrote {len(files)} files under {out}")


@main.command("verify")
@click.option("--data", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--content", is_flag=True, help="also decode every shard and check its content digest (or compute "
              "the content fingerprint of a dataset made before digests)")
def verify_cmd(data: Path, content: bool) -> None:
    """Check every shard of a dataset against the manifest's checksums; print what made it."""
    try:
        ds = WalkDataset(data, verify=True)
        m = ds.manifest
        fp = m.get("content_fingerprint")
        if content:
            digests = []
            for s in m["shards"]:
                got = shard_content(data / s["file"])
                if "content" in s and got["sha256"] != s["content"]["sha256"]:
                    raise McLocError(f"{data / s['file']}: its decoded content differs from the manifest's digest")
                digests.append(got["sha256"])
            fp = content_fingerprint(m["config"], digests)
    except McLocError as e:
        _fail(str(e))
    s = ds.summary()
    click.echo(f"ok: {s['scenes']} scenes ({s['splits']}), {s['frames']} frames, {s['bytes'] / 2**20:.1f} MiB")
    click.echo(f"fingerprint {dataset_fingerprint(data)} (files), {fp or 'not recorded (verify --content computes it)'}"
               " (content)")
    made = m.get("made_by")
    if made is None:
        click.echo("made by: not recorded (a dataset made before the manifest recorded it)")
    else:
        gl = made.get("gl", {})
        libs = ", ".join(f"{k} {made[k]}" for k in ("mcloc", "python", "numpy", "h5py", "hdf5", "pillow", "PyOpenGL",
                                                      "pyrender2") if k in made)
        click.echo(f"made by: {libs}; GL {gl.get('platform', '?')}: {gl.get('vendor', '?')}, "
                   f"{gl.get('renderer', '?')}, {gl.get('version', '?')}; CPU {made.get('cpu', '?')}")


@main.command("diff")
@click.argument("a", type=click.Path(path_type=Path))
@click.argument("b", type=click.Path(path_type=Path))
def diff_cmd(a: Path, b: Path) -> None:
    """Compare datasets A and B scene by scene and field by field on the decoded arrays: exit 0 when the content
    is equal (the files may differ), 1 when it differs, 2 on bad input."""
    for p in (a, b):
        if not (p / "manifest.json").is_file():
            _fail(f"{p}: not a dataset folder (no manifest.json)")
    try:
        d = diff(a, b)
    except McLocError as e:
        _fail(str(e))
    click.echo(d.report())
    sys.exit(0 if d.equal else 1)


if __name__ == "__main__":
    main()
