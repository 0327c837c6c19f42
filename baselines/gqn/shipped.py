"""Finding the checkpoints shipped with mcloc (``weights/MODEL-PRESET.pt``) and their provenance cards: what
scoring needs, without the training loop or the bundling code (:mod:`.bundled` writes them)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

WEIGHTS = Path(__file__).with_name("weights")


def bundled_checkpoint(model: str, preset: str, folder: Path | None = None) -> Path | None:
    """The shipped checkpoint of ``model`` at ``preset`` (in ``folder``, default :data:`WEIGHTS`), or None."""
    p = (folder or WEIGHTS) / f"{model}-{preset}.pt"
    return p if p.is_file() else None


def card(model: str, preset: str, folder: Path | None = None) -> dict[str, Any] | None:
    """The provenance card of a shipped checkpoint, or None."""
    p = (folder or WEIGHTS) / f"{model}-{preset}.json"
    return json.loads(p.read_text()) if p.is_file() else None
