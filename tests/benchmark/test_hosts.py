"""A generative run's searches in processes of their own, one kind each: nothing crosses between them."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from benchmark.api import LocalizerError
from benchmark.harness import BenchConfig, make_localizer, run
from benchmark.search import SearchPlan, grid_search

PLUGINS = "tests.benchmark.plugins_for_tests"


def _episodes(path: Path) -> list[dict]:
    return json.loads(path.read_text())["episodes"]


def test_a_plugin_remembering_one_search_for_the_other_gains_nothing_in_run(bench_data: Path, tmp_path: Path) -> None:
    from benchmark.episodes import EpisodeSource

    # in one process, on one instance, the memory works: the yaw search finds the true yaw at once
    src = EpisodeSource(bench_data)
    specs = src.specs((5,))
    truth = src.poses(specs)[:, -1]
    stolen = grid_search(make_localizer(f"{PLUGINS}:TargetMemo"), src.batch(specs), truth, "coarse")
    yaw_cells = stolen.yaw.argmax(1)
    assert np.array_equal(yaw_cells, [int(np.floor((t[3] + 180) % 360)) for t in truth])
    # in run, each kind of search has its own processes: the memory never meets the other search
    res = run(BenchConfig(f"{PLUGINS}:TargetMemo", bench_data, out=tmp_path, figures=0))
    eps = _episodes(res)
    assert eps and all(e["yaw_logp_true"] == pytest.approx(-np.log(360), abs=1e-12) for e in eps)
    assert all(e["xy_logp_true"] == pytest.approx(-np.log(10000), abs=1e-12) for e in eps)


def test_results_do_not_depend_on_the_number_of_search_processes(bench_data: Path, tmp_path: Path) -> None:
    one = run(BenchConfig("nearest_view", bench_data, out=tmp_path / "one", figures=1, workers=1))
    three = run(BenchConfig("nearest_view", bench_data, out=tmp_path / "three", figures=1, workers=3))
    a, b = json.loads(one.read_text()), json.loads(three.read_text())
    for k in ("created", "timing"):
        a.pop(k), b.pop(k)
    assert a == b


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_host_outlives_a_stop_sent_to_the_whole_process_group(bench_data: Path, sig: int) -> None:
    """Ctrl-C, and Slurm's SIGTERM, reach every process of the run: a host keeps serving, for the run's own
    process to stop it once it has taken back what the host holds (a host that died with its task would lose
    its answer)."""
    from benchmark.episodes import EpisodeSource
    from benchmark.hosts import Host, Role, close_hosts
    from benchmark.plugins import PluginSpec

    src = EpisodeSource(bench_data)
    batch = src.batch(src.specs((5,))[:2])
    host = Host(PluginSpec("context_prior", {}, "cpu", None), Role("localize", SearchPlan("coarse")))
    try:
        host.ready()
        os.kill(host.proc.pid, sig)
        host.submit(0, batch)
        res = host.recv()
        assert res.error is None and res.n == 0 and host.proc.poll() is None
    finally:
        close_hosts([host])
    assert host.proc.returncode == 0  # it ended when asked, not by the signal


def test_a_host_whose_parent_is_gone_ends_at_once_not_after_its_call(bench_data: Path) -> None:
    """The run's process killed (SIGKILL, the OOM killer) mid-call: its pipes close with no stop, and the host
    ends at once instead of computing for no one (a generative search: minutes of a core)."""
    import time

    from benchmark.episodes import EpisodeSource
    from benchmark.hosts import Host, Role
    from benchmark.plugins import PluginSpec

    src = EpisodeSource(bench_data)
    batch = src.batch(src.specs((5,))[:2])
    host = Host(PluginSpec(f"{PLUGINS}:Sleeps", {"scene": 1, "seconds": 60.0}, "cpu", None),
                Role("localize", SearchPlan("coarse")))
    try:
        host.ready()
        assert "k5-s1" in batch.keys
        host.submit(0, batch)
        time.sleep(0.5)  # the host is in its 60 s call
        host.tx.close()  # what the parent's death does to its ends of the pipes
        host.rx.close()
        host.proc.wait(timeout=10)
    finally:
        host.proc.kill()
        host.proc.wait()


def test_a_search_process_that_dies_is_an_error_naming_it(bench_data: Path, tmp_path: Path) -> None:
    with pytest.raises(LocalizerError, match=r"yaw process .* stopped unexpectedly \(exit code 3\)"):
        run(BenchConfig(f"{PLUGINS}:KillsItsProcess", bench_data, out=tmp_path, figures=0))
    assert not (tmp_path / "kills_its_process" / "results.json").exists()


def test_a_generative_runs_calling_process_keeps_no_plugin_instance(bench_data: Path, tmp_path: Path) -> None:
    """The searches run in processes that load the plugin themselves: the instance the calling process built
    (for the run's header) is released before they start, so that it holds no model (or GPU memory) for hours."""
    import gc

    from tests.benchmark import plugins_for_tests

    seen: list[int] = []

    def progress(done: int, total: int) -> None:
        gc.collect()
        seen.append(len(plugins_for_tests.LIVE))

    run(BenchConfig(f"{PLUGINS}:CountsInstances", bench_data, out=tmp_path, figures=0), progress)
    assert seen and set(seen) == {0}
