"""Crash-safe writes (``mcloc.files``): the file appears whole or not at all, whoever else writes it."""

from __future__ import annotations

from pathlib import Path

import pytest

from mcloc.files import atomic_open


def test_two_writers_of_one_file_at_once_each_replace_it_whole(tmp_path: Path) -> None:
    """As the Dask workers of one benchmark run build the same image cache's checksum: one writer's rename
    must not take the other's half-written file, nor leave it nothing to rename."""
    path = tmp_path / "cache.npy.sha256"
    with atomic_open(path) as first:
        first.write("first")
        with atomic_open(path) as second:
            second.write("second")
        assert path.read_text() == "second"
    assert path.read_text() == "first"
    assert not list(tmp_path.glob("*.tmp"))


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "table.md"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(path) as f:
        f.write("new, half")
        raise RuntimeError("cut")
    assert path.read_text() == "old" and not list(tmp_path.glob("*.tmp"))
