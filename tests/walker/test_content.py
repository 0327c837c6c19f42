"""The dataset's content, apart from its files: the golden content test, ``mcloc-gen diff`` and the content
fingerprint.

The golden test generates a tiny dataset (2 scenes at 32 x 32, seed 7) and compares every field's digest with
tests/walker/golden/content_tiny.json; on a mismatch it prints ``mcloc-gen diff``'s report against the
reference dataset committed beside it (made on the machine named in the golden file), so a machine of another
kind shows what differs. Update both only for a meant change of the generator: regenerate the reference with the
golden file's command and rewrite the JSON from its manifest."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from walker.checks import dataset_fingerprint
from walker.content import diff, shard_content

GOLDEN = Path(__file__).parent / "golden"
REFERENCE = GOLDEN / "content-tiny"
GEN = [sys.executable, "-m", "walker.cli"]


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("content") / "tiny"
    cmd = json.loads((GOLDEN / "content_tiny.json").read_text())["command"].split()[1:]
    r = subprocess.run([*GEN, *cmd, "--out", str(out), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


def test_the_generator_makes_the_golden_content(made: Path) -> None:
    golden = json.loads((GOLDEN / "content_tiny.json").read_text())
    man = json.loads((made / "manifest.json").read_text())
    got = {s["file"]: s["content"]["fields"] for s in man["shards"]}
    if got != golden["shards"] or man["content_fingerprint"] != golden["content_fingerprint"]:
        pytest.fail(f"the content differs from the golden file (made on {golden['made_on']['cpu']} with "
                    f"{golden['made_on']['gl']}); against the reference dataset:\n{diff(REFERENCE, made).report()}")


def test_the_reference_dataset_is_the_golden_content() -> None:
    golden = json.loads((GOLDEN / "content_tiny.json").read_text())
    assert {s: shard_content(REFERENCE / s)["fields"] for s in golden["shards"]} == golden["shards"]
    r = subprocess.run([*GEN, "verify", "--data", str(REFERENCE), "--content"], capture_output=True, text=True)
    assert r.returncode == 0 and f"{golden['content_fingerprint']} (content)" in r.stdout, r.stderr
    assert "made by: mcloc" in r.stdout and "; GL " in r.stdout and "; CPU " in r.stdout


def _rewrite(folder: Path, change: str) -> None:
    """Rewrite the train shard of ``folder``: ``layout`` keeps every value and changes the file (another chunking
    of the poses), ``pixel`` changes one pixel value of one frame; the manifest's checksums follow."""
    shard = folder / "train-00000.h5"
    with h5py.File(shard, "r+") as h:
        if change == "layout":
            poses = h["poses"][()]
            attrs = dict(h["poses"].attrs)
            del h["poses"]
            ds = h.create_dataset("poses", data=poses, chunks=(1, poses.shape[1], 5))
            ds.attrs.update(attrs)
        else:
            img = h["images"][0, 3]
            img[5, 7, 1] ^= 0x10
            h["images"][0, 3] = img
    from walker.shards import sha256

    man = json.loads((folder / "manifest.json").read_text())
    for s in man["shards"]:
        if s["file"] == shard.name:
            s["sha256"], s["bytes"] = sha256(shard), shard.stat().st_size
    (folder / "manifest.json").write_text(json.dumps(man))


def test_diff_tells_container_changes_from_content_changes(made: Path, tmp_path: Path) -> None:
    same = subprocess.run([*GEN, "diff", str(REFERENCE), str(made)], capture_output=True, text=True)
    assert same.returncode == 0 and same.stdout.startswith("same content"), same.stdout + same.stderr
    layout, pixel = tmp_path / "layout", tmp_path / "pixel"
    shutil.copytree(made, layout)
    shutil.copytree(made, pixel)
    _rewrite(layout, "layout")
    _rewrite(pixel, "pixel")
    assert dataset_fingerprint(layout) != dataset_fingerprint(made)
    r = subprocess.run([*GEN, "diff", str(made), str(layout)], capture_output=True, text=True)
    assert r.returncode == 0 and "the containers alone differ" in r.stdout, r.stdout
    assert shard_content(layout / "train-00000.h5") == shard_content(made / "train-00000.h5")
    r = subprocess.run([*GEN, "diff", str(made), str(pixel)], capture_output=True, text=True)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "first at train scene 0, field images" in r.stdout and "1 pixel values differ" in r.stdout
    assert "largest by 16" in r.stdout and "poses: exactly equal" in r.stdout
    assert not diff(made, pixel).equal and diff(made, layout).equal


def test_diff_of_something_else_is_exit_2(made: Path, tmp_path: Path) -> None:
    r = subprocess.run([*GEN, "diff", str(made), str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and "not a dataset folder" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_run_records_the_content_fingerprint_and_compares_by_it(made: Path, tmp_path: Path) -> None:
    layout = tmp_path / "layout"
    shutil.copytree(made, layout)
    _rewrite(layout, "layout")
    args = ["--model", "uniform", "--contexts", "5", "--figures", "0", "--quiet"]
    for d, out in ((made, "a"), (layout, "b")):
        r = subprocess.run([sys.executable, "-m", "benchmark.cli", "run", *args, "--data", str(d), "--out",
                            str(tmp_path / out)], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    a = json.loads((tmp_path / "a/uniform/results.json").read_text())["header"]["dataset"]
    b = json.loads((tmp_path / "b/uniform/results.json").read_text())["header"]["dataset"]
    assert a["content_fingerprint"] == b["content_fingerprint"] and a["fingerprint"] != b["fingerprint"]
    r = subprocess.run([sys.executable, "-m", "benchmark.cli", "table", str(tmp_path / "a/uniform/results.json"),
                        str(tmp_path / "b/uniform/results.json")], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.count("| uniform †") == 2 * 5, r.stderr  # one table, two rows per metric
