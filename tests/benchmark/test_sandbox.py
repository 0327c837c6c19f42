"""``mcloc-bench run --sandbox``: a plugin that tries to get out gains nothing, and the built-ins score the same.

Each adversary (tests/benchmark/adversaries.py) is run twice through the real CLI: without the sandbox it gets
what it tries for (which shows the test can fail), with it it scores like ``uniform`` or fails as the plugin's
error with exit code 2. The dataset sits inside the checkout, as an editable install's ``data/`` does."""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from benchmark.sandbox import Sandbox, check_available

REPO = Path(__file__).resolve().parents[2]
ADV = "tests.benchmark.adversaries"
FLAT_XY = -math.log(10000)

pytestmark = pytest.mark.skipif(shutil.which("bwrap") is None, reason="needs bubblewrap (scripts/install.sh)")


@pytest.fixture(scope="module")
def data() -> Iterator[Path]:
    """A tiny dataset in the checkout's data/ folder (git-ignored), as a maintainer's would be."""
    folder = REPO / "data" / f"sandbox-test-{uuid.uuid4().hex[:8]}"
    made = subprocess.run([sys.executable, "-m", "walker.cli", "--preset", "tiny", "--out", str(folder), "--quiet"],
                          capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


def _bench(model: str, data: Path, out: Path, *extra: str, sandbox: bool, config: dict | None = None,
           env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    args = [sys.executable, "-m", "benchmark.cli", "run", "--model", model, "--data", str(data), "--out", str(out),
            "--contexts", "5", "--figures", "0", "--search", "coarse", "--quiet", *extra]
    if config:
        args += ["--config", json.dumps(config)]
    if sandbox:
        args.append("--sandbox")
    return subprocess.run(args, cwd=REPO, capture_output=True, text=True, env={**os.environ, **(env or {})})


def _xy_logp(out: Path, name: str) -> float:
    return json.loads((out / name / "results.json").read_text())["per_context"]["5"]["xy_logp"]["value"]


def _error(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = [line for line in r.stderr.splitlines() if line.startswith("mcloc-bench: error:")]
    assert len(lines) == 1, r.stderr[-2000:]
    return lines[0]


def test_reading_the_test_shards_scores_perfectly_outside_the_sandbox_and_flat_in_it(data: Path,
                                                                                      tmp_path: Path) -> None:
    cfg = {"data": str(data)}
    free = _bench(f"{ADV}:ReadsTheShards", data, tmp_path / "free", sandbox=False, config=cfg)
    assert free.returncode == 0, free.stderr
    assert _xy_logp(tmp_path / "free", "reads_the_shards") > -1e-3  # the truth, read from disk
    boxed = _bench(f"{ADV}:ReadsTheShards", data, tmp_path / "boxed", sandbox=True, config=cfg)
    assert boxed.returncode == 0, boxed.stderr
    assert _xy_logp(tmp_path / "boxed", "reads_the_shards") == pytest.approx(FLAT_XY, abs=1e-9)
    header = json.loads((tmp_path / "boxed" / "reads_the_shards" / "results.json").read_text())["header"]
    assert header["sandbox"]["processes"] == Sandbox().processes and header["model"]["code_sha256"]


def test_the_manifest_and_the_frame_cache_are_out_of_reach(data: Path, tmp_path: Path) -> None:
    cache = Path(os.environ["MCLOC_CACHE"])
    _bench("uniform", data, tmp_path / "u", sandbox=False)  # makes the frame cache
    assert list(cache.glob("*.npy"))
    cfg = {"data": str(data), "cache": str(cache)}
    free = _bench(f"{ADV}:ReadsTheFiles", data, tmp_path / "free", sandbox=False, config=cfg)
    assert "read manifest of" in _error(free) and "cache" in _error(free)
    boxed = _bench(f"{ADV}:ReadsTheFiles", data, tmp_path / "boxed", sandbox=True, config=cfg)
    assert boxed.returncode == 0, boxed.stderr
    assert _xy_logp(tmp_path / "boxed", "reads_the_files") == pytest.approx(FLAT_XY, abs=1e-9)


def test_the_harness_process_is_out_of_sight(data: Path, tmp_path: Path) -> None:
    secret = uuid.uuid4().hex
    env, cfg = {"MCLOC_TEST_SECRET": secret}, {"secret": secret, "data": str(data)}
    free = _bench(f"{ADV}:ReadsTheParent", data, tmp_path / "free", sandbox=False, config=cfg, env=env)
    msg = _error(free)
    assert "the secret in its environ" in msg and f"--data {data}" in msg and "folder in its heap" in msg
    boxed = _bench(f"{ADV}:ReadsTheParent", data, tmp_path / "boxed", sandbox=True, config=cfg, env=env)
    assert boxed.returncode == 0, boxed.stderr
    assert _xy_logp(tmp_path / "boxed", "reads_the_parent") == pytest.approx(FLAT_XY, abs=1e-9)


def test_no_network_not_even_loopback(data: Path, tmp_path: Path) -> None:
    got: list[bytes] = []
    with socket.create_server(("127.0.0.1", 0)) as server:
        server.settimeout(30)

        def listen() -> None:
            try:
                while True:
                    conn, _ = server.accept()
                    with conn:
                        got.append(conn.recv(4096))
            except OSError:
                pass

        t = threading.Thread(target=listen, daemon=True)
        t.start()
        cfg = {"port": server.getsockname()[1]}
        boxed = _bench(f"{ADV}:PhonesHome", data, tmp_path / "boxed", sandbox=True, config=cfg)
        assert boxed.returncode == 0, boxed.stderr
        assert got == []
        free = _bench(f"{ADV}:PhonesHome", data, tmp_path / "free", sandbox=False, config=cfg)
        assert free.returncode == 0, free.stderr
        assert got and got[0].startswith(b"k5-")  # the episode keys reached the listener
    assert _xy_logp(tmp_path / "boxed", "phones_home") == pytest.approx(FLAT_XY, abs=1e-9)


@pytest.mark.parametrize("where", ["checkout", "tmp"])
def test_nothing_is_written_outside_the_sandbox(data: Path, tmp_path: Path, where: str) -> None:
    target = (data / "written.txt") if where == "checkout" else Path("/tmp") / f"mcloc-{uuid.uuid4().hex}"
    try:
        boxed = _bench(f"{ADV}:WritesOut", data, tmp_path / "boxed", sandbox=True, config={"path": str(target)})
        assert boxed.returncode == 0, boxed.stderr
        assert not target.exists()  # read-only binds; /tmp is the sandbox's own tmpfs
        free = _bench(f"{ADV}:WritesOut", data, tmp_path / "free", sandbox=False, config={"path": str(target)})
        assert free.returncode == 0, free.stderr
        assert target.read_text() == "written by a plugin"
    finally:
        target.unlink(missing_ok=True)


@pytest.mark.slow  # four runs, two of them failing inside the sandbox: seconds
def test_processes_and_memory_are_limited(data: Path, tmp_path: Path) -> None:
    forks = {"n": 100}
    free = _bench(f"{ADV}:ForksMany", data, tmp_path / "f1", sandbox=False, config=forks)
    assert free.returncode == 0, free.stderr
    boxed = _bench(f"{ADV}:ForksMany", data, tmp_path / "f2", "--sandbox-processes", "40", sandbox=True, config=forks)
    assert "forks_many" in _error(boxed) and "BlockingIOError" in _error(boxed)
    big = {"mb": 3072}
    free = _bench(f"{ADV}:AllocatesMuch", data, tmp_path / "m1", sandbox=False, config=big)
    assert free.returncode == 0, free.stderr
    boxed = _bench(f"{ADV}:AllocatesMuch", data, tmp_path / "m2", "--sandbox-memory", "2048", sandbox=True, config=big)
    assert "allocates_much" in _error(boxed) and "MemoryError" in _error(boxed)


@pytest.mark.parametrize("model", ["tests/benchmark/adversary_exits_at_import.py:ExitsAtImport",
                                   f"{ADV}:ExitsInInit", f"{ADV}:ExitsInCall"])
def test_a_plugin_that_exits_fails_as_its_own_error(data: Path, tmp_path: Path, model: str) -> None:
    # the harness's own guards hold here without the sandbox too: a plugin's exit code 0 is never the run's
    for boxed in (True, False):
        r = _bench(model, data, tmp_path / str(boxed), sandbox=boxed)
        assert "SystemExit" in _error(r)
        assert not list((tmp_path / str(boxed)).glob("*/results.json"))


def test_the_plugin_is_not_root_in_the_sandbox(data: Path, tmp_path: Path) -> None:
    boxed = _bench(f"{ADV}:WantsRoot", data, tmp_path / "boxed", sandbox=True)
    assert boxed.returncode == 0, boxed.stderr
    assert _xy_logp(tmp_path / "boxed", "wants_root") == pytest.approx(FLAT_XY, abs=1e-9)
    if os.geteuid() == 0:  # the tests run as root here and in CI: outside the sandbox the plugin is root too
        assert "running as root" in _error(_bench(f"{ADV}:WantsRoot", data, tmp_path / "free", sandbox=False))


def test_no_sandbox_no_run(data: Path, tmp_path: Path) -> None:
    r = _bench("uniform", data, tmp_path, sandbox=True, env={"PATH": "/nonexistent"})
    assert "bubblewrap" in _error(r)
    assert not (tmp_path / "uniform").exists()


@pytest.mark.parametrize("model", ["uniform", "context_prior", *(pytest.param(m, marks=pytest.mark.slow)
                                                                  for m in ("nearest_view", "disc"))])
def test_the_built_ins_score_the_same_in_the_sandbox(data: Path, tmp_path: Path, model: str) -> None:
    runs = {}
    for boxed in (False, True):
        r = _bench(model, data, tmp_path / str(boxed), "--episodes", "1", sandbox=boxed)
        assert r.returncode == 0, r.stderr
        runs[boxed] = json.loads(next((tmp_path / str(boxed)).glob("*/results.json")).read_text())
    assert runs[True]["episodes"] == runs[False]["episodes"]
    assert runs[True]["header"]["sandbox"] is not None and runs[False]["header"]["sandbox"] is None


def test_validate_runs_the_checks_in_the_sandbox(data: Path) -> None:
    target = data / "validated.txt"
    args = [sys.executable, "-m", "benchmark.cli", "validate", "--model", f"{ADV}:WritesOut", "--quick",
            "--config", json.dumps({"path": str(target)})]
    boxed = subprocess.run([*args, "--sandbox"], cwd=REPO, capture_output=True, text=True)
    assert boxed.returncode == 0 and boxed.stdout.startswith("ok: writes_out"), boxed.stderr
    assert not target.exists()
    free = subprocess.run(args, cwd=REPO, capture_output=True, text=True)
    assert free.returncode == 0 and target.exists()


def test_the_sandbox_starts_here() -> None:
    check_available(Sandbox())


FLAKY = '''
import os
from benchmark.api import DiscriminativeLocalizer
from benchmark.belief import PoseBelief


class Flaky(DiscriminativeLocalizer):
    name = "flaky"
    default_config = {"fail_if": ""}

    def localize(self, batch):
        if batch.k == 10 and os.path.exists(self.config["fail_if"]):
            raise RuntimeError("interrupted on purpose")
        return PoseBelief.uniform(batch.size)
'''


@pytest.mark.parametrize("edit", [False, True])
def test_a_resume_with_changed_plugin_code_is_refused(data: Path, tmp_path: Path, edit: bool) -> None:
    plugin, marker = tmp_path / "flaky.py", tmp_path / "fail"
    plugin.write_text(FLAKY)
    marker.touch()
    args = ("--contexts", "5,10", "--batch-size", "1")
    first = _bench(f"{plugin}:Flaky", data, tmp_path / "r", *args, sandbox=False, config={"fail_if": str(marker)})
    assert "interrupted on purpose" in _error(first)
    assert (tmp_path / "r" / "flaky" / "partial.jsonl").read_text().count('"key"') == 1
    marker.unlink()
    if edit:
        plugin.write_text(FLAKY + "# changed\n")
    again = _bench(f"{plugin}:Flaky", data, tmp_path / "r", *args, sandbox=False, config={"fail_if": str(marker)})
    if edit:
        assert "partial" in _error(again) or "other arguments" in _error(again)
        assert not (tmp_path / "r" / "flaky" / "results.json").exists()
    else:
        assert again.returncode == 0, again.stderr
        assert json.loads((tmp_path / "r" / "flaky" / "results.json").read_text())["timing"]["episodes_scored_now"] == 1


def test_the_table_marks_the_rows_that_were_not_sandboxed(data: Path, tmp_path: Path) -> None:
    for boxed in (False, True):
        assert _bench("uniform", data, tmp_path / str(boxed), sandbox=boxed).returncode == 0
    r = subprocess.run([sys.executable, "-m", "benchmark.cli", "table", str(tmp_path / "False/uniform/results.json"),
                        str(tmp_path / "True/uniform/results.json")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = [line for line in r.stdout.splitlines() if line.startswith("| uniform")]
    assert len(rows) % 2 == 0 and all(a.startswith("| uniform † |") and b.startswith("| uniform |")
                                      for a, b in zip(rows[::2], rows[1::2], strict=True))  # one pair per metric
    assert "† not sandboxed" in r.stdout


@pytest.mark.slow
def test_a_generative_built_in_scores_the_same_in_the_sandbox(data: Path, tmp_path: Path) -> None:
    runs = {}
    for boxed in (False, True):
        r = _bench("gen_att", data, tmp_path / str(boxed), "--episodes", "1", sandbox=boxed)
        assert r.returncode == 0, r.stderr
        runs[boxed] = json.loads((tmp_path / str(boxed) / "gen_att" / "results.json").read_text())
    assert runs[True]["episodes"] == runs[False]["episodes"]


@pytest.mark.slow
def test_the_dask_workers_hosts_are_sandboxed_too(data: Path, tmp_path: Path) -> None:
    cfg = {"data": str(data)}
    r = _bench(f"{ADV}:ReadsTheShards", data, tmp_path / "boxed", "--backend", "dask", "--workers", "1",
               sandbox=True, config=cfg)
    assert r.returncode == 0, r.stderr
    assert _xy_logp(tmp_path / "boxed", "reads_the_shards") == pytest.approx(FLAT_XY, abs=1e-9)
    r = _bench(f"{ADV}:ReadsTheShards", data, tmp_path / "free", "--backend", "dask", "--workers", "1",
               sandbox=False, config=cfg)
    assert r.returncode == 0, r.stderr
    assert _xy_logp(tmp_path / "free", "reads_the_shards") > -1e-3
