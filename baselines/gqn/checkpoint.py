"""Checkpoints: weights, the full run config (model, preset sizes, dataset fingerprint), optimizer state and the
iteration, in one file that loads with ``torch.load(weights_only=True)`` (tensors and plain containers only;
nothing is unpickled). Written to a temporary name, flushed and renamed, so a kill never leaves half a file.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from mcloc.errors import McLocError
from mcloc.files import atomic_open, not_a_file, read_json
from walker.shards import sha256

from .presets import MODELS, Sizes

FORMAT = "mcloc-gqn-checkpoint-v1"


class CheckpointError(McLocError, ValueError):
    """A checkpoint is missing, truncated, not a checkpoint, or of another model or preset."""


def save(path: Path, model: dict[str, torch.Tensor], config: dict[str, Any], iteration: int,
         optimizer: dict[str, Any] | None = None, extra: dict[str, Any] | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {"format": FORMAT, "config": json.dumps(config, sort_keys=True), "iteration": int(iteration),
            "model": {k: v.detach().cpu().contiguous() for k, v in model.items()},
            "extra": json.dumps(extra or {}, sort_keys=True)}
    if optimizer is not None:
        blob["optimizer"] = optimizer
    blob["digest"] = digest(blob)
    with atomic_open(path, "wb") as f:
        torch.save(blob, f)


def load(path: Path | str, model: str | None = None, sizes: dict[str, int] | None = None) -> dict[str, Any]:
    """The checkpoint's contents (``config`` and ``extra`` decoded); refuses another model or preset sizes."""
    path = Path(path)
    why = not_a_file(path, "checkpoint file")
    if why:
        raise CheckpointError(f"checkpoint {path} {why}")
    carded = _check_card(path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise CheckpointError(f"{path} is refused: it holds objects other than tensors and plain containers "
                              "(loading it would run code); it is not an mcloc checkpoint") from None
    except Exception as e:  # noqa: BLE001 - truncated zips and foreign files fail in many ways
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{path} is not a readable checkpoint (truncated or another kind of file): "
                              f"{first[:200]}") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an mcloc GQN checkpoint (expected format {FORMAT!r})")
    written = blob.get("digest")
    if written is None:
        if not carded:
            _unverified(path)
    elif written != digest(blob):
        raise CheckpointError(f"checkpoint {path} is corrupted: its contents do not match the checksum written with "
                              "it (a damaged copy or a changed file); use an intact copy")
    blob = dict(blob)
    blob["config"] = json.loads(blob["config"])
    blob["extra"] = json.loads(blob.get("extra", "{}"))
    cfg = blob["config"]
    if model is not None and cfg.get("model") != model:
        raise CheckpointError(f"{path} holds a {cfg.get('model')!r} model, not {model!r}")
    if sizes is not None and complete_sizes(cfg.get("sizes"), cfg.get("model")) != complete_sizes(sizes, cfg.get("model")):
        raise CheckpointError(f"{path} holds preset {cfg.get('preset')!r} with sizes {cfg.get('sizes')}, "
                              f"which differ from the requested {sizes}")
    return blob


def digest(blob: dict[str, Any]) -> str:
    """sha256 over everything in a checkpoint but its digest: every tensor's name, dtype, shape and bytes, and
    every other value's repr, in sorted key order (the zip container's own bytes do not enter)."""
    h = hashlib.sha256()

    def walk(name: str, v: Any) -> None:
        if isinstance(v, torch.Tensor):
            t = v.detach().cpu().contiguous().reshape(-1)
            h.update(f"{name}:{t.dtype}:{tuple(v.shape)}\n".encode())
            h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        elif isinstance(v, dict):
            for k in sorted(v, key=str):
                walk(f"{name}/{k}", v[k])
        elif isinstance(v, list | tuple):
            for i, x in enumerate(v):
                walk(f"{name}[{i}]", x)
        else:
            h.update(f"{name}={v!r}\n".encode())

    walk("", {k: v for k, v in blob.items() if k != "digest"})
    return h.hexdigest()


def _check_card(path: Path) -> bool:
    """A bundled checkpoint (a provenance card ``NAME.json`` beside ``NAME.pt`` names it) must have the card's
    sha256; True when a card vouched for the file."""
    card = path.with_suffix(".json")
    if not card.is_file():
        return False
    try:
        c = read_json(card, "provenance card", limit=1 << 20)
    except McLocError:
        return False
    if not isinstance(c, dict) or c.get("checkpoint") != path.name or not isinstance(c.get("sha256"), str):
        return False
    if sha256(path) != c["sha256"]:
        raise CheckpointError(f"checkpoint {path} is corrupted: its sha256 differs from the one on its card {card} "
                              "(a damaged or changed file); reinstall or fetch an intact copy")
    return True


def _unverified(path: Path) -> None:
    """A checkpoint from before checkpoints carried a digest: loaded, and said once on stderr."""
    import sys

    print(f"mcloc: note: checkpoint {path} carries no checksum (written by an older mcloc); it is loaded unverified",
          file=sys.stderr)


def complete_sizes(sizes: Any, model: str | None = None) -> Any:
    """Sizes with the defaults of keys added since a checkpoint was written (an older file lacks them), and,
    given ``model``, as that model reads them (:meth:`Sizes.for_model`)."""
    try:
        s = Sizes.from_dict(sizes if isinstance(sizes, dict) else asdict(sizes))
    except (TypeError, ValueError):
        return sizes
    return (s.for_model(model) if model in MODELS else s).to_dict()
