"""``--backend dask`` on a real LocalCluster of 2 worker processes: the same results as a local run, a worker
killed mid-run, an interrupted run resumed."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from benchmark.api import LocalizerError
from benchmark.harness import BenchConfig, BenchError, run

PLUGINS = "tests.benchmark.plugins_for_tests"
pytestmark = pytest.mark.slow  # a cluster and its workers' plugin hosts: about a minute in all


@pytest.fixture(scope="module")
def cluster() -> Any:
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


def _same(a: Path, b: Path) -> None:
    ra, rb = json.loads(a.read_text()), json.loads(b.read_text())
    for k in ("created", "timing"):
        ra.pop(k), rb.pop(k)
    assert ra["episodes"] == rb["episodes"]  # the same records in the same order
    assert ra == rb


def _hosts_running() -> int:
    """On a worker: its plugin hosts still running."""
    from benchmark import dask_backend

    return sum(h.proc.poll() is None for h, _ in dask_backend._hosts.values())


def _hosts_left(cluster: Any) -> list[int]:
    from distributed import Client

    with Client(cluster.scheduler_address) as c:
        return sorted(c.run(_hosts_running).values())


@pytest.mark.parametrize("model", ["context_prior", "nearest_view"])
def test_a_dask_run_gives_the_local_runs_results(bench_data: Path, tmp_path: Path, cluster: Any, model: str) -> None:
    local = run(BenchConfig(model, bench_data, out=tmp_path / "local", figures=1))
    dask = run(BenchConfig(model, bench_data, out=tmp_path / "dask", figures=1, backend="dask",
                           scheduler=cluster.scheduler_address))
    _same(local, dask)
    assert (dask.parent / "figures").is_dir() and (dask.parent / "table.md").is_file()
    assert _hosts_left(cluster) == [0, 0]  # no worker keeps the plugin loaded (memory, a GPU) after the run


def test_the_plugin_is_built_on_the_workers_never_in_the_calling_process(bench_data: Path, tmp_path: Path,
                                                                         cluster: Any) -> None:
    """The header's instance too: its device and resolved config are the workers' (a run sent from a login node
    without a GPU can use --device cuda); a plugin file and a checkpoint named by relative paths are found from
    any folder (relative to the calling process's)."""
    from distributed import Client

    from tests.benchmark.plugins_for_tests import NOT_IN_PROCESS_WEIGHTS

    cfg = {"data": str(bench_data), "not_in_pid": os.getpid()}
    with pytest.raises(LocalizerError, match="which was to build none"):  # a local run builds one here
        run(BenchConfig(f"{PLUGINS}:NotInProcess", bench_data, out=tmp_path / "local", figures=0, config=cfg))
    plugin = os.path.relpath(Path(__file__).with_name("plugins_for_tests.py"))
    weights = tmp_path / "weights" / "ck.bin"
    weights.parent.mkdir()
    weights.write_bytes(NOT_IN_PROCESS_WEIGHTS)
    ck = os.path.relpath(weights)
    with Client(cluster.scheduler_address) as c:
        folders = c.run(os.getcwd)
        c.run(os.chdir, str(tmp_path))  # the workers' folder is not this process's, as on another machine
        try:
            res = json.loads(run(BenchConfig(f"{plugin}:NotInProcess", bench_data, out=tmp_path / "dask", figures=0,
                                             config=cfg, checkpoint=ck, backend="dask",
                                             scheduler=cluster.scheduler_address)).read_text())
        finally:
            for worker, folder in folders.items():
                c.run(os.chdir, folder, workers=[worker])
    assert res["header"]["model"]["spec"] == f"{plugin}:NotInProcess"  # recorded as typed
    assert res["header"]["model"]["config"] == cfg
    assert res["header"]["model"]["checkpoint"] == ck  # recorded as typed, as a local run records it
    assert res["header"]["model"]["checkpoint_sha256"] == hashlib.sha256(NOT_IN_PROCESS_WEIGHTS).hexdigest()
    for k in ("5", "10", "20"):
        assert res["per_context"][k]["xy_mse"]["value"] == 0.0 and res["per_context"][k]["yaw_mse_rad2"]["value"] == 0.0


def test_the_device_is_the_workers_one(bench_data: Path, tmp_path: Path, cluster: Any) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("needs a machine without CUDA, to see whose device is checked")
    with pytest.raises(BenchError, match=r"^on Dask worker .*: --device cuda: no CUDA device is available here"):
        run(BenchConfig("uniform", bench_data, out=tmp_path, device="cuda", backend="dask", scheduler=cluster.scheduler_address))
    assert not (tmp_path / "uniform").exists()


def test_a_workers_refusal_is_one_line_without_the_workers_log(bench_data: Path, tmp_path: Path) -> None:
    """On the command's own LocalCluster the workers write to its stderr: a user's error raised in a task would
    add Dask's ERROR block and a traceback there."""
    import torch

    if torch.cuda.is_available():
        pytest.skip("needs a machine without CUDA")
    r = subprocess.run([sys.executable, "-m", "benchmark.cli", "run", "--model", "uniform", "--data", str(bench_data),
                        "--out", str(tmp_path), "--device", "cuda", "--backend", "dask"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "no CUDA device is available here" in r.stderr, r.stderr
    assert "Compute Failed" not in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_worker_killed_mid_run_loses_nothing_and_counts_nothing_twice(bench_data: Path, tmp_path: Path,
                                                                        cluster: Any) -> None:
    from distributed import Client

    cfg = {"delay": 0.05}
    local = run(BenchConfig(f"{PLUGINS}:SlowGenerative", bench_data, out=tmp_path / "local", figures=0, config=cfg, batch_size=1))
    with Client(cluster.scheduler_address) as c:
        pids = list(c.run(os.getpid).values())
    killed: list[int] = []

    def progress(done: int, total: int) -> None:
        if done and not killed:  # one batch in: a worker dies while others are running
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

    dask = run(BenchConfig(f"{PLUGINS}:SlowGenerative", bench_data, out=tmp_path / "dask", figures=0, config=cfg,
                           batch_size=1, backend="dask", scheduler=cluster.scheduler_address), progress)
    assert killed
    _same(local, dask)


def test_an_interrupted_dask_run_resumes(bench_data: Path, tmp_path: Path, cluster: Any) -> None:
    marker = tmp_path / "fail"
    marker.touch()
    cfg = {"fail_if": str(marker)}
    kw: dict[str, Any] = {"figures": 0, "config": cfg, "batch_size": 1}
    with pytest.raises(LocalizerError, match="interrupted on purpose"):
        run(BenchConfig(f"{PLUGINS}:SlowGenerative", bench_data, out=tmp_path / "dask", backend="dask",
                        scheduler=cluster.scheduler_address, **kw))
    assert _hosts_left(cluster) == [0, 0]  # a failed run closes its hosts too
    partial = tmp_path / "dask" / "slow_generative" / "partial.jsonl"
    kept = partial.read_text().count('"key"')
    assert kept >= 2  # the batches in flight beside the failing k = 10 one were scored and kept
    marker.unlink()
    dask = run(BenchConfig(f"{PLUGINS}:SlowGenerative", bench_data, out=tmp_path / "dask", backend="dask",
                           scheduler=cluster.scheduler_address, **kw))
    assert json.loads(dask.read_text())["timing"]["episodes_scored_now"] == 6 - kept
    _same(run(BenchConfig(f"{PLUGINS}:SlowGenerative", bench_data, out=tmp_path / "local", **kw)), dask)


def _set_idle(seconds: float) -> None:
    from benchmark import dask_backend

    dask_backend.HOST_IDLE_S = seconds


def test_the_hosts_of_a_run_whose_process_was_killed_are_closed_once_idle(bench_data: Path, tmp_path: Path,
                                                                         cluster: Any) -> None:
    """A SIGKILLed calling process cannot release its hosts; the workers close them once no task uses them."""
    import subprocess
    import sys

    from distributed import Client

    with Client(cluster.scheduler_address) as c:
        c.run(_set_idle, 2.0)
    try:
        partial = tmp_path / "slow_generative" / "partial.jsonl"
        proc = subprocess.Popen([sys.executable, "-m", "benchmark.cli", "run", "--model", f"{PLUGINS}:SlowGenerative",
                                 "--data", str(bench_data), "--out", str(tmp_path), "--figures", "0", "--batch-size",
                                 "1", "--config", json.dumps({"delay": 0.1}), "--backend", "dask", "--scheduler",
                                 cluster.scheduler_address], stdout=subprocess.DEVNULL,
                                stderr=(tmp_path / "stderr").open("w"))
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None and not (partial.exists() and '"key"' in partial.read_text()):
            time.sleep(0.05)
        assert proc.poll() is None, (tmp_path / "stderr").read_text()
        proc.kill()
        proc.wait()
        assert sum(_hosts_left(cluster)) > 0  # the run's hosts outlive its process
        deadline = time.time() + 60
        while time.time() < deadline and _hosts_left(cluster) != [0, 0]:
            time.sleep(0.2)
        assert _hosts_left(cluster) == [0, 0]
    finally:
        with Client(cluster.scheduler_address) as c:
            c.run(_set_idle, 600.0)


def test_a_task_at_work_keeps_its_runs_idle_hosts_and_their_end_closes_them(bench_data: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """On one worker (here, this process): while an x, y task of a run computes for longer than HOST_IDLE_S, the
    run's idle yaw host stays (the run is alive); once no task has used them for HOST_IDLE_S, both close."""

    from benchmark import dask_backend
    from benchmark.hosts import Role
    from benchmark.plugins import PluginSpec
    from benchmark.search import SearchPlan

    monkeypatch.setattr(dask_backend, "HOST_IDLE_S", 0.5)
    spec = PluginSpec(f"{PLUGINS}:SlowGenerative", {}, "cpu", None)
    xy, xy_busy = dask_backend._host(spec, Role("xy", SearchPlan("coarse")), "run-1")
    yaw, _ = dask_backend._host(spec, Role("yaw", SearchPlan("coarse")), "run-1")
    try:
        with xy_busy:  # a task at work on the x, y host
            time.sleep(2.0)
            assert xy.proc.poll() is None and yaw.proc.poll() is None
        dask_backend._given_back("run-1")
        deadline = time.time() + 10
        while time.time() < deadline and (xy.proc.poll() is None or yaw.proc.poll() is None):
            time.sleep(0.05)
        assert xy.proc.poll() is not None and yaw.proc.poll() is not None
        assert not [k for k in dask_backend._hosts if k[-1] == "run-1"]
    finally:
        dask_backend.release_hosts("run-1")


def test_an_unreachable_scheduler_is_one_line_and_exit_2(bench_data: Path, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    from click.testing import CliRunner

    from benchmark.cli import main
    from mcloc import dask_client

    monkeypatch.setattr(dask_client, "SCHEDULER_TIMEOUT_S", 2)  # the client retries a refused port until then

    r = CliRunner().invoke(main, ["run", "--model", "uniform", "--data", str(bench_data), "--out", str(tmp_path),
                                  "--backend", "dask", "--scheduler", "tcp://127.0.0.1:9"], catch_exceptions=False)
    assert r.exit_code == 2 and "cannot reach the Dask scheduler" in r.output
    assert not (tmp_path / "uniform" / "results.json").exists()
