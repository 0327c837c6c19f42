"""The user's stop on ``mcloc-bench run``: Ctrl-C as a terminal sends it (SIGINT to the whole process group),
SIGTERM as Slurm sends it (to every process of the job) and as ``kill`` does (to the run's process alone, here
a job a shell put in the background, with SIGINT ignored). The run stops at once with exit code 128 + the
signal's number and a line saying where the scored episodes are, leaves no process behind, keeps every episode
it scored, and the same command resumes it to the results of a run never interrupted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmark.harness import BenchConfig, run
from benchmark.results import read_partial_line
from tests.conftest import sigint_at_default

HERE = Path(__file__).parent
PLUGINS = HERE / "plugins_for_tests.py"
BENCH = [sys.executable, "-m", "benchmark.cli"]


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def _running_in_group(pgid: int, within_s: float) -> list[str]:
    """The processes of group ``pgid`` still running (not zombies) once ``within_s`` seconds have passed or
    none is left (a LocalCluster's workers take a moment to end after the run closes it)."""
    deadline = time.time() + within_s
    while True:
        left = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue  # ended meanwhile
            if int(fields[2]) == pgid and fields[0] != "Z":
                left.append(stat.parent.name)
        if not left or time.time() > deadline:
            return left
        time.sleep(0.05)


def _sigint_ignored() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# (signal, sent to the whole process group, how the run was started)
STOPS = {"ctrl-c": (signal.SIGINT, True, sigint_at_default),
         "slurm": (signal.SIGTERM, True, sigint_at_default),
         "kill": (signal.SIGTERM, False, _sigint_ignored)}
WORDS = {signal.SIGINT: "interrupted", signal.SIGTERM: "stopped by SIGTERM"}


def _stop_after_first_episode(args: list[str], partial: Path, stop: str) -> tuple[int, str, float]:
    sig, to_group, started = STOPS[stop]
    proc = subprocess.Popen(args, start_new_session=True, preexec_fn=started, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(_lines(partial)) < 2 and proc.poll() is None:
        time.sleep(0.02)
    assert proc.poll() is None and len(_lines(partial)) >= 2, "the run never scored a first episode"
    if to_group:
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)
    t = time.time()
    _, err = proc.communicate(timeout=60)
    stopped_in = time.time() - t
    assert _running_in_group(proc.pid, within_s=10) == [], "a plugin host or worker was left running"
    return proc.returncode, err, stopped_in


CFG = {"delay": 0.15}  # each search call sleeps: the run is mid-way when the first episode is logged


@pytest.fixture(scope="module")
def straight(bench_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The results of the same run, never interrupted."""
    return json.loads(run(BenchConfig(f"{PLUGINS}:SlowGenerative", bench_data, out=tmp_path_factory.mktemp("straight"),
                                      figures=0, config=CFG, workers=1, contexts=(5, 10))).read_text())


# the fast suite stops one local run; the other four ways start more processes (a LocalCluster for dask)
@pytest.mark.parametrize(("backend", "stop"), [("local", "ctrl-c"), *(pytest.param(*c, marks=pytest.mark.slow) for c in (
    ("dask", "ctrl-c"), ("local", "slurm"), ("local", "kill"), ("dask", "slurm")))])
def test_a_stopped_generative_run_resumes_to_the_same_results(bench_data: Path, tmp_path: Path, straight: dict,
                                                              backend: str, stop: str) -> None:
    """With ``--backend dask`` the LocalCluster's worker processes get the SIGINT too: no traceback of theirs."""
    args = [*BENCH, "run", "--model", f"{PLUGINS}:SlowGenerative", "--data", str(bench_data), "--out",
            str(tmp_path / "cut"), "--figures", "0", "--config", json.dumps(CFG), "--workers", "1",
            "--contexts", "5,10", "--backend", backend]
    partial = tmp_path / "cut" / "slow_generative" / "partial.jsonl"
    code, err, stopped_in = _stop_after_first_episode(args, partial, stop)
    sig = STOPS[stop][0]
    assert code == 128 + sig, err
    assert f"{WORDS[sig]}: the episodes scored so far are kept in {partial}" in err and "Traceback" not in err, err
    assert stopped_in < 10  # not the rest of the run (4 episodes, several 0.15 s calls each)
    kept = _lines(partial)
    assert len(kept) >= 2 and not (partial.parent / "results.json").exists()
    # resumed locally: a log is either backend's to resume (a Dask run resumed on Dask: test_dask_backend.py)
    r = subprocess.run([*args[:-1], "local"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    resumed = json.loads((partial.parent / "results.json").read_text())
    assert resumed["episodes"] == straight["episodes"] and resumed["per_context"] == straight["per_context"]
    # the stopped part's seconds up to its last batch count in the run's time; the times file goes with the log
    timing = resumed["timing"]
    assert timing["parts"] == 2 and timing["total_s_all_parts"] > timing["total_s"], timing
    assert not partial.exists() and not (partial.parent / "partial.time.json").exists()
    by_key = {e["key"]: e for e in resumed["episodes"]}
    assert all(by_key[r["key"]] == r for r in (read_partial_line(x, n, partial) for n, x in enumerate(kept[1:], 2)))


@pytest.mark.parametrize("stop", ["ctrl-c", "kill"])
def test_a_stop_inside_a_plugin_call_is_the_users_not_the_plugins_failure(bench_data: Path, tmp_path: Path,
                                                                           stop: str) -> None:
    """The plugin runs in the calling process: the signal lands in its call (a 60 s sleep on scene 1)."""
    args = [*BENCH, "run", "--model", f"{PLUGINS}:Sleeps", "--data", str(bench_data), "--out", str(tmp_path),
            "--figures", "0", "--batch-size", "1", "--config", json.dumps({"scene": 1, "seconds": 60.0})]
    partial = tmp_path / "sleeps" / "partial.jsonl"
    code, err, stopped_in = _stop_after_first_episode(args, partial, stop)
    sig = STOPS[stop][0]
    assert code == 128 + sig and f"{WORDS[sig]}: the episodes scored so far are kept" in err, err
    assert "raised KeyboardInterrupt" not in err and stopped_in < 10, err
    assert len(_lines(partial)) >= 2
