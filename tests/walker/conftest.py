"""A tiny real dataset, generated once per test session with the real renderer and real HDF5 files."""

from __future__ import annotations

from pathlib import Path

import pytest

from walker.config import GenConfig
from walker.generate import generate

TINY = {"scenes": 4, "size": 32, "shard_size": 2, "test_fraction": 0.25,
        "policy": {"frames": 12}, "prune": {"min_displacement": 3.0}, "render": {"view_distance": 24}}


def tiny_config(**over: object) -> GenConfig:
    d = {**TINY, **over}
    return GenConfig.from_dict(d)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tiny") / "data"
    generate(tiny_config(), out, workers=1)
    return out
