"""A tiny real dataset, generated once per test session with the real renderer and real HDF5 files."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import tiny_config, tiny_dataset_at

__all__ = ["tiny_config"]


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_dataset_at(tmp_path_factory, "tiny")
