"""mcloc-gen end to end on tiny datasets: determinism across workers, resume after SIGKILL, Dask, bad input."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.conftest import sigint_at_default
from walker.generate import generate
from walker.labels import normalize
from walker.reader import WalkDataset
from worldgen import Pose, Renderer

from .conftest import tiny_config

CLI = [sys.executable, "-m", "walker.cli"]
TINY_ARGS = ["--scenes", "4", "--size", "32", "--shard-size", "2", "--test-fraction", "0.25", "--frames", "12", "--quiet"]


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def _tiny_json(tmp: Path) -> Path:
    p = tmp / "extra.json"
    p.write_text(json.dumps({"prune": {"min_displacement": 3.0}, "render": {"view_distance": 24}}))
    return p


def test_layout_labels_and_metadata(tiny_dataset: Path) -> None:
    man = json.loads((tiny_dataset / "manifest.json").read_text())
    assert man["splits"]["train"]["scenes"] == 3 and man["splits"]["test"]["scenes"] == 1
    assert [s["file"] for s in man["shards"]] == ["train-00000.h5", "train-00001.h5", "test-00000.h5"]
    assert not (tiny_dataset / ".work").exists()
    with h5py.File(tiny_dataset / "train-00000.h5") as h:
        assert h["images"].shape == (2, 12, 32, 32, 3) and h["images"].dtype == np.uint8
        assert h["images"].chunks == (1, 1, 32, 32, 3) and h["images"].compression == "gzip"
        assert h["poses"].shape == (2, 12, 5) and h["poses"].dtype == np.float32
        assert h.attrs["format_version"] == 1
        assert json.loads(h.attrs["config"])["policy"]["frames"] == 12
        raw, poses, centre = h["poses_raw"][:], h["poses"][:], h["centre"][:]
    for k in range(2):  # the normalization stored is exactly the documented one
        want, c = normalize(raw[k], 20.0)
        assert np.array_equal(poses[k], want) and np.array_equal(centre[k], c)
    ds = WalkDataset(tiny_dataset, verify=True)
    assert ds.scene("test", 0).index == 3  # the held-out scenes are the last indices


def test_a_frame_re_renders_bit_exactly_from_the_metadata(tiny_dataset: Path) -> None:
    ds = WalkDataset(tiny_dataset)
    sc = ds.scene("train", 1)
    world = ds.world("train", 1)
    with Renderer(ds.config.render) as r:
        for f in (0, 7):
            img = r.render(world, Pose.from_array(sc.poses_raw[f]))
            assert np.array_equal(img, sc.images[f])


def test_same_files_whatever_the_worker_count_and_rerun_is_a_no_op(tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "w2"
    generate(tiny_config(), out, workers=2)
    assert _files(out) == _files(tiny_dataset)
    s = generate(tiny_config(), out, workers=2)
    assert s.nothing_to_do and s.scenes_generated == 0


def test_dask_backend_gives_the_same_files(tiny_dataset: Path, tmp_path: Path) -> None:
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        generate(tiny_config(), tmp_path / "dask", backend="dask", scheduler=cluster.scheduler_address)
    assert _files(tmp_path / "dask") == _files(tiny_dataset)


@pytest.mark.parametrize("when", ["first scene saved", "first shard written"])
def test_resumes_after_sigkill_with_nothing_lost_or_duplicated(tiny_dataset: Path, tmp_path: Path, when: str) -> None:
    out = tmp_path / "killed"
    args = [*CLI, *TINY_ARGS, "--workers", "1", "--config", str(_tiny_json(tmp_path)), "--out", str(out)]
    proc = subprocess.Popen(args, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 120

    def reached() -> bool:
        if when == "first shard written":
            return (out / "train-00000.h5").exists()
        return any((out / ".work" / "scenes").glob("*.npz")) if (out / ".work" / "scenes").exists() else False

    while time.time() < deadline and not reached():  # kill while more work is in flight
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert reached() and not (out / "manifest.json").exists()
    # A work folder handed over with pickles in it: resuming must never open them (no code runs).
    marker = tmp_path / "pwned"
    scenes = out / ".work" / "scenes"
    scenes.mkdir(parents=True, exist_ok=True)
    for i in range(3):
        (scenes / f"{i:08d}.pkl").write_bytes(_pickle_payload(f"touch {marker}"))
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert not marker.exists(), "resuming unpickled a file from the work folder"
    assert _files(out) == _files(tiny_dataset)
    r = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "nothing to do" in r.stdout


@pytest.mark.parametrize(("sig", "words"), [(signal.SIGINT, "interrupted"), (signal.SIGTERM, "stopped by SIGTERM")],
                         ids=["ctrl-c", "sigterm"])
def test_a_stop_exits_128_plus_the_signal_and_the_same_command_resumes(tiny_dataset: Path, tmp_path: Path,
                                                                      sig: int, words: str) -> None:
    """A terminal's Ctrl-C, or Slurm's SIGTERM: the signal to the whole process group, the workers included."""
    out = tmp_path / "cut"
    args = [*CLI, *TINY_ARGS, "--workers", "2", "--config", str(_tiny_json(tmp_path)), "--out", str(out)]
    proc = subprocess.Popen(args, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=sigint_at_default)
    scenes, deadline = out / ".work" / "scenes", time.time() + 120
    while time.time() < deadline and not (scenes.exists() and any(scenes.glob("*.npz"))) and proc.poll() is None:
        time.sleep(0.02)
    assert proc.poll() is None, "finished before the first scene was saved"
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, err
    assert f"{words}: the scenes finished so far are kept in {out / '.work'}" in err and "Traceback" not in err
    assert not (out / "manifest.json").exists()
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert _files(out) == _files(tiny_dataset)


def _pickle_payload(cmd: str) -> bytes:
    import pickle

    class Payload:
        def __reduce__(self):  # noqa: ANN204 - what an attacker's pickle does when loaded
            return (os.system, (cmd,))

    return pickle.dumps(Payload())


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120)


def test_bad_input_exits_2_and_overwrites_nothing(tiny_dataset: Path, tmp_path: Path) -> None:
    r = _run(["--scenes", "0", "--out", str(tmp_path / "x")])
    assert r.returncode == 2 and "--scenes" in r.stderr
    f = tmp_path / "file"
    f.write_text("keep")
    r = _run(["--scenes", "2", "--out", str(f)])
    assert r.returncode == 2 and "not a folder" in r.stderr and f.read_text() == "keep"
    r = _run(["--scenes", "2", "--out", "/proc/mcloc-cannot-write-here"])
    assert r.returncode == 2 and "cannot create" in r.stderr
    # A complete dataset and other arguments: refused, untouched.
    copy = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy)
    before = _files(copy)
    r = _run([*TINY_ARGS, "--seed", "1", "--config", str(_tiny_json(tmp_path)), "--out", str(copy)])
    assert r.returncode == 2 and "other arguments" in r.stderr and "seed" in r.stderr
    # A corrupted shard: refused with its name, nothing rewritten.
    p = copy / "train-00001.h5"
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    before = _files(copy)
    r = _run([*TINY_ARGS, "--config", str(_tiny_json(tmp_path)), "--out", str(copy)])
    assert r.returncode == 2 and "train-00001.h5" in r.stderr and "corrupted" in r.stderr
    assert _files(copy) == before
    r = _run(["verify", "--data", str(copy)])
    assert r.returncode == 2 and "train-00001.h5" in r.stderr
    r = _run(["--scenes", "2", "--out", str(tmp_path / "y"), "--config", str(tmp_path / "missing.json")])
    assert r.returncode == 2
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"polcy": {}}))
    r = _run(["--scenes", "2", "--out", str(tmp_path / "y"), "--config", str(bad)])
    assert r.returncode == 2 and "did you mean 'policy'" in r.stderr


def test_a_missing_shard_is_regenerated_identically(tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "partial"
    shutil.copytree(tiny_dataset, out)
    (out / "test-00000.h5").unlink()
    s = generate(tiny_config(), out, workers=1)
    assert s.scenes_generated == 1
    assert _files(out) == _files(tiny_dataset)


def test_worker_count_is_honoured(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import walker.generate as G

    seen = []
    monkeypatch.setattr(G, "run_local", lambda cfg, todo, workers: seen.append(workers) or iter(()))
    with pytest.raises(RuntimeError, match="unfinished"):  # nothing was produced by the stub
        generate(tiny_config(), tmp_path / "a", workers=1)
    with pytest.raises(RuntimeError):
        generate(tiny_config(), tmp_path / "b")
    assert seen == [1, os.cpu_count() or 1]
    with pytest.raises(G.GenError, match="--workers"):
        generate(tiny_config(), tmp_path / "c", workers=0)


def test_generation_refuses_a_foreign_folder(tmp_path: Path) -> None:
    from walker.generate import GenError

    (tmp_path / "train-00000.h5").write_bytes(b"not ours")
    with pytest.raises(GenError, match="not made by this run"):
        generate(tiny_config(), tmp_path, workers=1)
