"""A tiny real dataset for training tests (real rendering, real HDF5)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import tiny_dataset_at


@pytest.fixture(scope="session")
def train_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_dataset_at(tmp_path_factory, "train", scenes=6, shard_size=3, test_fraction=0.34, policy={"frames": 24})
