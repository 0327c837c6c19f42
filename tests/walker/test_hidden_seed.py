"""A hidden test split: ``mcloc-gen --seed-file`` records a commitment to the seed, never the seed itself, in
the dataset, its output and the results of a run on it; the same command resumes, another seed is refused."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np

from walker.reader import WalkDataset

GEN = [sys.executable, "-m", "walker.cli", "--preset", "tiny", "--quiet"]


def _gen(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*GEN, *args], capture_output=True, text=True)


def _everything_in(folder: Path) -> bytes:
    return b"".join(p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file())


def test_the_seed_stays_in_its_file(tmp_path: Path) -> None:
    seed_file, data = tmp_path / "secret" / "seed", tmp_path / "hidden"
    seed_file.parent.mkdir()
    made = _gen("--seed-file", str(seed_file), "--out", str(data))
    assert made.returncode == 0, made.stderr
    assert stat.S_IMODE(seed_file.stat().st_mode) == 0o600
    seed = seed_file.read_text().strip()
    assert seed.isdigit() and int(seed) > 2**32  # a fresh 63-bit seed, not a guessable one
    assert seed.encode() not in _everything_in(data) and seed not in made.stdout + made.stderr
    assert json.loads((data / "manifest.json").read_text())["config"]["seed"].startswith("hidden:")
    # the split is the seed's: the same walks as the public command with that seed
    public = _gen("--seed", seed, "--out", str(tmp_path / "public"))
    assert public.returncode == 0, public.stderr
    a, b = WalkDataset(data), WalkDataset(tmp_path / "public")
    assert np.array_equal(a.split_poses("test", raw=True), b.split_poses("test", raw=True))
    assert not np.array_equal(a.split_poses("test", raw=True),
                              WalkDataset(_made(tmp_path / "zero", "--seed", "0")).split_poses("test", raw=True))
    # a run on it records the dataset's fingerprint, never the seed
    run = subprocess.run([sys.executable, "-m", "benchmark.cli", "run", "--model", "uniform", "--data", str(data),
                          "--out", str(tmp_path / "r"), "--figures", "0", "--contexts", "5", "--quiet"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert seed.encode() not in _everything_in(tmp_path / "r") and seed not in run.stdout + run.stderr


def _made(out: Path, *args: str) -> Path:
    r = _gen(*args, "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def test_the_same_seed_file_resumes_and_another_is_refused(tmp_path: Path) -> None:
    seed_file, other, data = tmp_path / "seed", tmp_path / "other", tmp_path / "d"
    _made(data, "--seed-file", str(seed_file))
    again = _gen("--seed-file", str(seed_file), "--out", str(data))
    assert again.returncode == 0 and "nothing to do" in again.stdout
    other.write_text("12345\n")
    refused = _gen("--seed-file", str(other), "--out", str(data))
    assert refused.returncode == 2 and "other arguments" in refused.stderr
    assert "12345" not in refused.stderr and seed_file.read_text().strip() not in refused.stderr


def test_bad_seed_files_are_one_line(tmp_path: Path) -> None:
    bad, superscript = tmp_path / "bad", tmp_path / "superscript"
    bad.write_text("not a seed\n")
    superscript.write_text("12\u00b3\n")  # str.isdigit passes it, int() refuses it
    for args, want in ((["--seed-file", str(bad)], "does not hold a seed"),
                       (["--seed-file", str(superscript)], "does not hold a seed"),
                       (["--seed-file", str(tmp_path / "s"), "--seed", "3"], "both give the seed")):
        r = _gen(*args, "--out", str(tmp_path / "o"))
        assert r.returncode == 2 and want in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
