"""Checkpoints shipped with mcloc: the four models at the ``small`` preset, trained by ``mcloc-train``.

This module writes them (``mcloc-train bundle``); :mod:`.shipped` finds them. Each is
``weights/MODEL-PRESET.pt``, a regular checkpoint (:mod:`.checkpoint`, loaded without unpickling) that holds
the weights only, stored as float16 to halve the size (loaded back into float32 parameters), beside a
provenance card ``weights/MODEL-PRESET.json``: the dataset command and fingerprint, the commit, an equivalent
training command, iterations, training wall time, the machine, and the final training and validation losses.
``mcloc-train bundle RUN`` writes both from a run folder; ``mcloc-bench run --model MODEL`` loads the bundled
checkpoint when no ``--checkpoint`` is given.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
from dataclasses import fields
from pathlib import Path
from typing import Any

import torch

from mcloc.errors import McLocError
from mcloc.files import atomic_open, make_folder, read_json
from mcloc.precision import cpu_model
from walker.shards import sha256

from . import checkpoint
from .config import TrainConfig, default_anneal
from .presets import GENERATIVE
from .runlog import read_log
from .shipped import WEIGHTS, bundled_checkpoint, card
from .train import recorded_segments

__all__ = ["WEIGHTS", "bundle", "bundled_checkpoint", "card", "training_command"]

LAST_ROWS = 20  # training losses on the card: the mean of the last LAST_ROWS logged iterations


def training_command(cfg: dict[str, Any], iteration: int) -> str:
    """``mcloc-train`` commands that train the run's checkpoint at ``iteration`` from scratch, bit for bit:
    every setting that changes the weights, and the sigma schedule the run fixed when it started (a run
    continued with ``--resume --iterations N`` keeps the schedule of its first ``--iterations``). A run that
    switched between eager and compiled steps (``compile_segments``) is replayed segment by segment."""
    segs = [s for s in recorded_segments(cfg) if s[0] < iteration]
    ends = [s[0] for s in segs[1:]] + [iteration]
    cmds = []
    for n, ((_, compiled), end) in enumerate(zip(segs, ends, strict=True)):
        parts = ["mcloc-train"]
        for f in fields(TrainConfig):
            card, v = f.metadata.get("card"), cfg.get(f.name, f.default)
            if f.name == "iterations":
                v = end
            elif f.name == "context_min" and v == cfg["context"]:
                continue                                  # the resolved default: always the context size
            elif f.name == "anneal_iterations":
                if cfg["model"] in GENERATIVE and v and v != default_anneal(end):
                    parts.append(f"--anneal-iterations {v}")
                continue
            if card == "always" or (card == "set" and v != f.default):
                parts.append(f"--{f.name.replace('_', '-')} {v}")
        if compiled:
            parts.append("--compile")
        if n:
            parts.append("--resume")
        cmds.append(" ".join(parts))
    return " && ".join(cmds)


def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                             text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _losses(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The card's losses from the run's log records."""
    if not rows:
        return {}
    tail = rows[-LAST_ROWS:]
    keys = [k for k in tail[-1] if k == "loss" or k.startswith(("nll_", "kl", "recon", "bits"))]
    train = {k: sum(r[k] for r in tail) / len(tail) for k in keys if all(k in r for r in tail)}
    val = next(({k[4:]: v for k, v in r.items() if k.startswith("val_")} for r in reversed(rows)
                if "val_loss" in r), {})
    return {"train": train, "train_rows": len(tail), "validation": val, "wall_s": rows[-1].get("wall_s")}


def _calibration(path: Path, src: Path, model: str) -> dict[str, Any]:
    """The fit that ``mcloc-train calibrate`` wrote to ``path``, checked to be of ``src``'s weights."""
    try:
        cal = read_json(path, "calibration")
    except McLocError as e:
        raise checkpoint.CheckpointError(str(e)) from None
    if not isinstance(cal, dict) or not isinstance(cal.get("temperature"), dict):
        raise checkpoint.CheckpointError(f"calibration {path} was not written by mcloc-train calibrate")
    if cal.get("checkpoint_sha256") != sha256(src) or cal.get("model") != model:
        raise checkpoint.CheckpointError(f"calibration {path} was fitted on other weights than {src}'s "
                                         "(its checkpoint_sha256 differs): calibrate this run's last.pt")
    return cal


class BundleError(McLocError):
    """A run that cannot be bundled, or a folder that cannot take the bundle."""


def bundle(run: Path, folder: Path | str, dataset_command: str | None = None, note: str | None = None,
           calibration: Path | None = None, force: bool = False) -> Path:
    """Write ``folder/MODEL-PRESET.pt`` (float16 weights only) and its card from run folder ``run``; with
    ``calibration`` (a generative run's ``mcloc-train calibrate`` output), the fitted temperatures too. Weights
    already in ``folder`` are replaced only with ``force``; a run whose last loss or weights are not finite is
    refused."""
    run, folder = Path(run), Path(folder)
    src = run / "last.pt"
    blob = checkpoint.load(src)
    cfg = blob["config"]
    name = f"{cfg['model']}-{cfg['preset']}"
    cal = _calibration(calibration, src, cfg["model"]) if calibration is not None else None
    rows = read_log(run)
    _check_finite(run, rows, blob)
    _check_target(folder, name, force)
    weights = {k: (v.half() if v.is_floating_point() else v) for k, v in blob["model"].items()}
    out = folder / f"{name}.pt"
    extra: dict[str, Any] = {"bundled_from_sha256": sha256(src), "weights_dtype": "float16"}
    if cal is not None:
        extra["temperature"] = cal["temperature"]
    try:
        checkpoint.save(out, weights, cfg, blob["iteration"], extra=extra)
        _write_card(folder / f"{name}.json", _card(cfg, blob, out, rows, src, dataset_command, note, cal))
    except OSError as e:
        raise BundleError(f"--out {folder}: cannot write the bundle ({e.strerror or e})") from None
    return out


def _check_finite(run: Path, rows: list[dict[str, Any]], blob: dict[str, Any]) -> None:
    last = rows[-1].get("loss") if rows else None
    if not isinstance(last, int | float) or not math.isfinite(last):
        raise BundleError(f"{run}: its last logged loss is {last!r}, not a finite number; a diverged or unlogged "
                          "run is not bundled")
    bad = next((k for k, v in blob["model"].items() if v.is_floating_point() and not bool(torch.isfinite(v).all())),
               None)
    if bad is not None:
        raise BundleError(f"{run}/last.pt: weight {bad} holds NaN or infinite values; the run is not bundled")


def _check_target(folder: Path, name: str, force: bool) -> None:
    """The output rule for a bundle: a folder that can be written, and no weights replaced without ``force``."""
    make_folder(folder, BundleError)
    for p in (folder / f"{name}.pt", folder / f"{name}.json"):
        if p.is_symlink() or (p.exists() and not p.is_file()):
            raise BundleError(f"--out {folder}: {p} exists and is not a regular file; it is left as it is")
        if p.exists() and not force:
            raise BundleError(f"--out {folder} already holds {p.name}; pass --force to replace that bundle")


def _card(cfg: dict[str, Any], blob: dict[str, Any], out: Path, rows: list[dict[str, Any]], src: Path,
          dataset_command: str | None, note: str | None, cal: dict[str, Any] | None) -> dict[str, Any]:
    manifest = Path(cfg["data"]) / "manifest.json"
    scenes = None
    try:
        splits = read_json(manifest, "manifest").get("splits", {}) if manifest.is_file() else {}
        scenes = {k: v.get("scenes") for k, v in splits.items()} or None
    except (McLocError, AttributeError):
        scenes = None
    card = {"model": cfg["model"], "preset": cfg["preset"], "checkpoint": out.name, "sha256": sha256(out),
            "weights_dtype": "float16", "iterations": blob["iteration"],
            "dataset": {"command": dataset_command, "fingerprint": cfg.get("fingerprint"), "scenes": scenes},
            "commit": _commit(), "training_command": training_command(cfg, blob["iteration"]),
            "machine": {"platform": platform.platform(), "cpu": cpu_model(), "cores": os.cpu_count(),
                        "device": cfg.get("device"), "threads": cfg.get("threads"), "torch": torch.__version__},
            **_losses(rows), "note": note}
    if cfg.get("init") is not None:
        # the training command names --init by path; the digest says which weights it held then
        card["init"] = {"path": cfg["init"], "sha256": cfg.get("init_sha256")}
    if cal is not None:
        card["calibration"] = {**{k: v for k, v in cal.items() if k not in ("per_k", "checkpoint")},
                               "per_k": {k: {a: v[a] for a in ("at_1", "at_fit")} for k, v in cal["per_k"].items()}}
    return card


def _write_card(path: Path, card: dict[str, Any]) -> None:
    with atomic_open(path, "w") as f:
        f.write(json.dumps(card, indent=1, sort_keys=True) + "\n")
