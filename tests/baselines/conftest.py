"""A tiny real dataset for training tests (real rendering, real HDF5), and the frame cache kept in tmp."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from walker.config import GenConfig
from walker.generate import generate
from walker.presets import preset

TRAIN = preset("tiny", scenes=6, shard_size=3, test_fraction=0.34, policy={"frames": 24})


@pytest.fixture(scope="session", autouse=True)
def _cache_in_tmp(tmp_path_factory: pytest.TempPathFactory) -> None:
    os.environ["MCLOC_CACHE"] = str(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="session")
def train_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("train") / "data"
    generate(GenConfig.from_dict(TRAIN), out, workers=1)
    return out
