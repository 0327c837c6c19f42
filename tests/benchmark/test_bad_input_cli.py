"""The second round of bad inputs to ``mcloc-bench``: each gets one line naming the problem and exit code 2, and
nothing already written is lost; results are never scored from corrupted data; a plugin that exits, hangs or
is loaded from a file behaves as a user needs."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from benchmark.cli import main
from benchmark.harness import BenchConfig, run
from mcloc.files import folder_lock

HERE = Path(__file__).parent
PLUGINS = HERE / "plugins_for_tests.py"
BENCH = [sys.executable, "-m", "benchmark.cli"]


@pytest.fixture(scope="module")
def scored(bench_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished uniform run (its results.json)."""
    return run(BenchConfig("uniform", bench_data, out=tmp_path_factory.mktemp("scored"), figures=0))


def _manifest_with(bench_data: Path, tmp: Path, edit: str) -> Path:
    data = tmp / "data"
    shutil.copytree(bench_data, data)
    man = json.loads((data / "manifest.json").read_text())
    if edit == "missing_shard":
        man["splits"]["test"]["shards"].append("test-99999.h5")
    else:
        man["shards"][-1]["file"] = edit
        man["splits"]["test"]["shards"][-1] = edit
    (data / "manifest.json").write_text(json.dumps(man))
    return data


CASES = {
    # name: (arguments, what the one line must say); {data}, {results}, {tmp} are filled in
    "table --out an input": (["table", "{results}", "--out", "{results}"], "is one of the results files"),
    "table --out another results file": (["table", "{results}", "--out", "{tmp}/r/results.json"],
                                         "is not a table that mcloc-bench wrote"),
    "table of one file twice": (["table", "{results}", "{results}"], "is given twice"),
    "table of /dev/zero": (["table", "/dev/zero"], "is larger than 64 MiB"),
    "config @/dev/zero": (["run", "--model", "uniform", "--data", "{data}", "--config", "@/dev/zero"],
                          "is larger than 64 MiB"),
    "config nested deeply": (["run", "--model", "uniform", "--data", "{data}", "--config", "[" * 100000],
                             "nested too deeply"),
    "contexts with an empty item": (["run", "--model", "uniform", "--data", "{data}", "--contexts", "5,,10"],
                                    "none left empty"),
    "batch size 0": (["run", "--model", "uniform", "--data", "{data}", "--batch-size", "0"],
                     "--batch-size must be >= 1"),
    "call timeout 1e10": (["run", "--model", "uniform", "--data", "{data}", "--call-timeout", "1e10"],
                          "at most 604800"),
    **{f"scheduler {a!r}": (["run", "--model", "uniform", "--data", "{data}", "--backend", "dask", "--scheduler", a],
                            "is not a Dask scheduler address") for a in ("bad", "", "http://127.0.0.1:8787", "tcp://[::1")},
    "table --out a folder": (["table", "{results}", "--out", "{tmp}"], "is a folder"),
    "table --out /dev/full": (["table", "{results}", "--out", "/dev/full"], "is not a regular file"),
    "run --out /proc/x": (["run", "--model", "uniform", "--data", "{data}", "--out", "/proc/x"], "cannot create"),
    "run --seed -1": (["run", "--model", "uniform", "--data", "{data}", "--seed", "-1"], "--seed must be in [0, 2^63)"),
    "config NaN": (["run", "--model", "nearest_image", "--data", "{data}", "--config", '{"temperature": NaN}'],
                   "NaN is not a number JSON allows"),
    "config negative temperature": (["run", "--model", "nearest_image", "--data", "{data}", "--config",
                                     '{"temperature": -1}'], "'temperature' must be a finite number > 0"),
    "config of the wrong type": (["run", "--model", "nearest_image", "--data", "{data}", "--config",
                                  '{"cells": "8"}'], "'cells' must be int"),
    "model not a python file": (["run", "--model", "/etc/passwd:X", "--data", "{data}"], "is not a Python file"),
    "contexts a superscript digit": (["run", "--model", "uniform", "--data", "{data}", "--contexts", "5,\u00b2"],
                                     "comma-separated positive integers"),
    "contexts twice": (["run", "--model", "uniform", "--data", "{data}", "--contexts", "5,5"],
                       "names a context size twice"),
    "checkpoint a folder": (["run", "--model", "disc", "--data", "{data}", "--checkpoint", "{tmp}"],
                            "is a folder, not a checkpoint file"),
    "call timeout 0": (["run", "--model", "uniform", "--data", "{data}", "--call-timeout", "0"],
                       "--call-timeout must be a positive"),
    "split names a shard not listed": (["run", "--model", "uniform", "--data", "{missing_shard}"],
                                       "which the shards list lacks"),
    "workers 0": (["run", "--model", "nearest_view", "--data", "{data}", "--workers", "0"], "--workers must be >= 1"),
    "scheduler without dask": (["run", "--model", "uniform", "--data", "{data}", "--scheduler", "tcp://x:1"],
                               "--scheduler needs --backend dask"),
    "workers with a scheduler": (["run", "--model", "uniform", "--data", "{data}", "--backend", "dask",
                                  "--scheduler", "tcp://x:1", "--workers", "2"], "--workers has no effect"),
    "shard is /dev/zero": (["run", "--model", "uniform", "--data", "{/dev/zero}"], "is not a plain file name"),
    "shard leaves the folder": (["run", "--model", "uniform", "--data", "{../x.h5}"], "is not a plain file name"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_bench_input_is_one_line_and_exit_2(case: str, bench_data: Path, scored: Path, tmp_path: Path) -> None:
    args, says = CASES[case]
    before = scored.read_bytes()
    fill = {"{data}": str(bench_data), "{results}": str(scored), "{tmp}": str(tmp_path)}
    for edit in ("missing_shard", "/dev/zero", "../x.h5"):
        key = "{" + edit + "}"
        if key in args:
            fill[key] = str(_manifest_with(bench_data, tmp_path / "m", edit))
    argv = [fill.get(a, a).replace("{tmp}", str(tmp_path)) for a in args]
    if "{tmp}/r/results.json" in args:
        (tmp_path / "r").mkdir()
        shutil.copy(scored, tmp_path / "r" / "results.json")
    r = CliRunner().invoke(main, argv, catch_exceptions=False)
    assert r.exit_code == 2, r.output
    lines = [x for x in r.output.splitlines() if x.startswith("mcloc-bench: error:")]
    assert len(lines) == 1 and says in lines[0], r.output
    assert scored.read_bytes() == before
    if "{tmp}/r/results.json" in args:
        assert (tmp_path / "r" / "results.json").read_bytes() == before


def test_table_out_writes_markdown_beside_the_results(scored: Path, tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["table", str(scored), "--out", str(tmp_path / "t.md")], catch_exceptions=False)
    assert r.exit_code == 0 and (tmp_path / "t.md").read_text().startswith("### xy_mse")
    before = (tmp_path / "t.md").stat().st_mtime_ns
    r = CliRunner().invoke(main, ["table", str(scored), "--out", str(tmp_path / "t.md")], catch_exceptions=False)
    assert r.exit_code == 0 and (tmp_path / "t.md").stat().st_mtime_ns != before   # its own table is replaced


OTHERS = {  # files table --out must never replace: name -> where a copy comes from (None: made here)
    "manifest.json": "{data}/manifest.json", "last.pt": "WEIGHTS/disc-small_match.pt", "partial.jsonl": None,
    "notes.md": None}


@pytest.mark.parametrize("name", sorted(OTHERS))
def test_table_out_never_replaces_a_file_it_did_not_make(name: str, bench_data: Path, scored: Path,
                                                         tmp_path: Path) -> None:
    from baselines.gqn.shipped import WEIGHTS

    target = tmp_path / name
    src = OTHERS[name]
    if src is None:
        target.write_text(json.dumps(json.loads(scored.read_text())["header"]) + "\n" if name == "partial.jsonl"
                          else "# my notes\n")
    else:
        shutil.copy(src.replace("{data}", str(bench_data)).replace("WEIGHTS", str(WEIGHTS)), target)
    before = target.read_bytes()
    r = CliRunner().invoke(main, ["table", str(scored), "--out", str(target)], catch_exceptions=False)
    assert r.exit_code == 2 and "is not a table that mcloc-bench wrote; it is left as it is" in r.output, r.output
    assert target.read_bytes() == before


def _partial_of(bench_data: Path, tmp_path: Path) -> tuple[list[str], Path]:
    """A finished run's partial log, as a run stopped after every episode would leave it (its lines, its path)."""
    res = run(BenchConfig("uniform", bench_data, out=tmp_path / "whole", figures=0))
    d = json.loads(res.read_text())
    part = tmp_path / "cut" / "uniform" / "partial.jsonl"
    part.parent.mkdir(parents=True)
    from benchmark.results import partial_line

    lines = [json.dumps(d["header"])] + [partial_line(json.dumps(e, separators=(",", ":"))) for e in d["episodes"]]
    return lines, part


@pytest.mark.parametrize("change", ["a digit changed", "a line cut short"])
def test_a_corrupted_middle_line_of_the_partial_log_is_one_line_naming_it(change: str, bench_data: Path,
                                                                          tmp_path: Path) -> None:
    lines, part = _partial_of(bench_data, tmp_path)
    i = 2
    lines[i] = lines[i].replace('"k":5', '"k":6') if change == "a digit changed" else lines[i][:50]
    part.write_text("\n".join(lines) + "\n")
    before = part.read_bytes()
    r = CliRunner().invoke(main, ["run", "--model", "uniform", "--data", str(bench_data), "--out",
                                  str(tmp_path / "cut"), "--figures", "0"], catch_exceptions=False)
    assert r.exit_code == 2 and f"{part} line {i + 1} is corrupted" in r.output, r.output
    assert part.read_bytes() == before and not (part.parent / "results.json").exists()


def test_a_partial_log_that_is_a_folder_is_one_line(bench_data: Path, tmp_path: Path) -> None:
    (tmp_path / "uniform" / "partial.jsonl").mkdir(parents=True)
    r = CliRunner().invoke(main, ["run", "--model", "uniform", "--data", str(bench_data), "--out", str(tmp_path),
                                  "--figures", "0"], catch_exceptions=False)
    assert r.exit_code == 2 and "partial.jsonl is not a regular file" in r.output, r.output


def test_bundled_weights_that_differ_from_their_card_are_refused(bench_data: Path, tmp_path: Path) -> None:
    from baselines.gqn.shipped import WEIGHTS

    for f in ("disc-small_match.pt", "disc-small_match.json"):
        shutil.copy(WEIGHTS / f, tmp_path / f)
    ck = tmp_path / "disc-small_match.pt"
    argv = ["run", "--model", "disc", "--data", str(bench_data), "--checkpoint", str(ck), "--figures", "0",
            "--contexts", "5", "--episodes", "1"]
    r = CliRunner().invoke(main, [*argv, "--out", str(tmp_path / "intact")], catch_exceptions=False)
    assert r.exit_code == 0, r.output                      # the copy with its card scores
    b = bytearray(ck.read_bytes())
    for i in range(len(b) // 2, len(b) // 2 + 1000):
        b[i] ^= 0xFF
    ck.write_bytes(bytes(b))
    r = CliRunner().invoke(main, [*argv, "--out", str(tmp_path / "flipped")], catch_exceptions=False)
    assert r.exit_code == 2 and "its sha256 differs from the one on its card" in r.output, r.output
    assert not (tmp_path / "flipped" / "disc" / "results.json").exists()


def test_a_plugin_given_as_a_file_resumes_in_a_new_process(bench_data: Path, tmp_path: Path) -> None:
    """The module name of a file plugin is part of the run's identity: it must not change between processes
    (Python's str hash does, per process)."""
    base = [*BENCH, "run", "--model", f"{PLUGINS}:Flaky", "--data", str(bench_data), "--out", str(tmp_path),
            "--figures", "0", "--batch-size", "1"]
    log = tmp_path / "scored.log"
    env = {**os.environ, "MCLOC_TEST_LOG": str(log), "MCLOC_TEST_FAIL": "1", "PYTHONHASHSEED": "1"}
    r = subprocess.run(base, capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "interrupted" in r.stderr
    first = log.read_text().split()
    env = {**env, "PYTHONHASHSEED": "2"}
    del env["MCLOC_TEST_FAIL"]
    r = subprocess.run(base, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    again = log.read_text().split()[len(first):]
    res = json.loads((tmp_path / "flaky" / "results.json").read_text())
    assert not set(first) & set(again) and len(first) + len(again) == len(res["episodes"])


@pytest.mark.parametrize("config,says", [({"code": 0}, "raised SystemExit(0)"), ({"code": 3}, "raised SystemExit(3)"),
                                         ({"interrupt": True}, "raised KeyboardInterrupt")])
def test_a_plugin_that_exits_is_the_plugins_failure(bench_data: Path, tmp_path: Path, config: dict,
                                                    says: str) -> None:
    r = subprocess.run([*BENCH, "run", "--model", f"{PLUGINS}:Exits", "--data", str(bench_data), "--out",
                        str(tmp_path), "--figures", "0", "--batch-size", "1", "--config", json.dumps(config)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "exits" / "results.json").exists()
    assert len((tmp_path / "exits" / "partial.jsonl").read_text().splitlines()) > 1   # header + what was scored


def test_call_timeout_stops_a_hanging_plugin_and_the_run_resumes(bench_data: Path, tmp_path: Path) -> None:
    argv = ["run", "--model", f"{PLUGINS}:Sleeps", "--data", str(bench_data), "--out", str(tmp_path), "--figures",
            "0", "--batch-size", "1"]
    r = CliRunner().invoke(main, [*argv, "--call-timeout", "0.5"], catch_exceptions=False)
    assert r.exit_code == 2 and "took longer than --call-timeout 0.5 s on episodes k5-s1" in r.output, r.output
    r = CliRunner().invoke(main, [*argv, "--config", '{"seconds": 0.0}'], catch_exceptions=False)
    assert r.exit_code == 2 and "other arguments" in r.output   # another config is another run
    shutil.rmtree(tmp_path / "sleeps")
    r = CliRunner().invoke(main, [*argv, "--call-timeout", "0.5", "--config", '{"scene": 7}'], catch_exceptions=False)
    assert r.exit_code == 0, r.output


def test_a_second_run_into_the_same_out_is_refused(bench_data: Path, tmp_path: Path) -> None:
    with folder_lock(tmp_path / "uniform", "mcloc-bench run"):
        r = CliRunner().invoke(main, ["run", "--model", "uniform", "--data", str(bench_data), "--out", str(tmp_path)],
                               catch_exceptions=False)
    assert r.exit_code == 2 and "another mcloc-bench run is writing into" in r.output
    assert not (tmp_path / "uniform" / "partial.jsonl").exists()


def test_a_shard_changed_with_its_mtime_restored_is_refused(bench_data: Path, tmp_path: Path) -> None:
    import h5py

    data = tmp_path / "data"
    shutil.copytree(bench_data, data)
    run(BenchConfig("uniform", data, out=tmp_path / "first", figures=0))   # a first check of the untouched split
    shard = sorted(data.glob("test-*.h5"))[0]
    st = shard.stat()
    with h5py.File(shard, "r+") as h:
        h["poses_raw"][0, 0, 0] += 1.0
    os.utime(shard, ns=(st.st_atime_ns, st.st_mtime_ns))
    r = CliRunner().invoke(main, ["run", "--model", "uniform", "--data", str(data), "--out", str(tmp_path / "r")],
                           catch_exceptions=False)
    assert r.exit_code == 2 and f"shard {shard} is corrupted" in r.output


def test_a_changed_frame_cache_is_rebuilt_not_scored(bench_data: Path, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MCLOC_CACHE", str(tmp_path / "cache"))
    clean = json.loads(run(BenchConfig("nearest_image", bench_data, out=tmp_path / "a", figures=0)).read_text())["episodes"]
    (cache,) = (tmp_path / "cache").glob("*-test-32.npy")
    arr = np.load(cache, mmap_mode="r+")
    arr[...] = 0
    arr.flush()
    del arr
    again = json.loads(run(BenchConfig("nearest_image", bench_data, out=tmp_path / "b", figures=0)).read_text())["episodes"]
    assert again == clean
    assert np.load(cache).any()   # rebuilt from the verified shards


def test_a_dataset_without_test_scenes_is_exit_2_naming_the_split_rule(tmp_path_factory: pytest.TempPathFactory,
                                                                       tmp_path: Path) -> None:
    from tests.conftest import tiny_dataset_at

    data = tiny_dataset_at(tmp_path_factory, "no_test", scenes=2, test_fraction=0.0)
    r = CliRunner().invoke(main, ["run", "--model", "uniform", "--data", str(data), "--out", str(tmp_path)],
                           catch_exceptions=False)
    assert r.exit_code == 2
    assert "has no test scenes" in r.output and "round(2 x 0)" in r.output and "--test-fraction" in r.output
    assert len(r.output.strip().splitlines()) == 1
