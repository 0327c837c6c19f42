"""A tiny real dataset with a test split long enough for k = 20 (real rendering, real HDF5)."""

from __future__ import annotations

from pathlib import Path

import pytest

from walker.config import GenConfig
from walker.generate import generate
from walker.presets import preset

BENCH = preset("tiny", scenes=5, shard_size=3, test_fraction=0.4, policy={"frames": 24})


@pytest.fixture(scope="session", autouse=True)
def _cache_in_tmp(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep the benchmark's frame cache out of the user's home during tests (subprocesses inherit it)."""
    import os

    os.environ["MCLOC_CACHE"] = str(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="session")
def bench_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bench") / "data"
    generate(GenConfig.from_dict(BENCH), out, workers=1)
    return out
