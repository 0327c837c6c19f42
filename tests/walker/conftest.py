"""A tiny real dataset, generated once per test session with the real renderer and real HDF5 files."""

from __future__ import annotations

from pathlib import Path

import pytest

from walker.config import GenConfig
from walker.generate import generate
from walker.presets import preset


def tiny_config(**over: object) -> GenConfig:
    return GenConfig.from_dict(preset("tiny", **over))


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tiny") / "data"
    generate(tiny_config(), out, workers=1)
    return out
