"""A tiny real dataset with a test split long enough for k = 20 (real rendering, real HDF5)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import tiny_dataset_at


@pytest.fixture(scope="session")
def bench_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_dataset_at(tmp_path_factory, "bench", scenes=5, shard_size=3, test_fraction=0.4, policy={"frames": 24})
