"""Bad input reaching the benchmark gives one-line errors with exit code 2, naming the file at fault."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from mcloc.errors import McLocError
from walker.reader import WalkDataset
from walker.shards import ShardError

BENCH = [sys.executable, "-m", "benchmark.cli"]


def test_a_frame_that_cannot_be_decoded_names_its_shard(bench_data: Path, tmp_path: Path) -> None:
    data = tmp_path / "data"
    shutil.copytree(bench_data, data)
    shard = sorted(data.glob("train-*.h5"))[0]
    with h5py.File(shard, "r+") as h:
        h["images"].id.write_direct_chunk((0, 1, 0, 0, 0), b"not a deflate stream")
    ds = WalkDataset(data)
    with pytest.raises(ShardError, match=rf"{shard.name}: frame 1 of scene 0 cannot be decoded"):
        ds.scene("train", 0)
    assert issubclass(ShardError, McLocError) and ShardError("x").exit_code == 2


def test_out_that_is_a_file_is_refused(bench_data: Path, tmp_path: Path) -> None:
    f = tmp_path / "results.txt"
    f.write_text("keep")
    r = subprocess.run([*BENCH, "--model", "uniform", "--data", str(bench_data), "--out", str(f)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "is a file, not a folder" in r.stderr and "Traceback" not in r.stderr
    assert f.read_text() == "keep"
