"""The plugin API: registry, conformance checker over every registered localizer, a third-party package
installed with pip, failure handling and resuming, and the mcloc-bench CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from benchmark import check_localizer
from benchmark.api import DiscriminativeLocalizer, LocalizerError
from benchmark.harness import BenchConfig, run
from benchmark.registry import available, resolve

HERE = Path(__file__).parent
PLUGINS = HERE / "plugins_for_tests.py"
REPO = HERE.parents[1]
BENCH = [sys.executable, "-m", "benchmark.cli"]
sys.path.insert(0, str(HERE))


def test_builtins_are_registered_through_the_entry_point_group() -> None:
    names = available()
    for n in ("uniform", "context_prior", "nearest_image", "nearest_view", "gen", "gen_att", "gen_map", "gen_att_map",
              "disc", "disc_att"):
        assert n in names and names[n].startswith("baselines.")


@pytest.mark.parametrize("name", sorted(available()))
def test_every_registered_localizer_passes_the_checker(name: str) -> None:
    cls = resolve(name)
    # The learned models pass at their default (small) preset too (`mcloc-bench validate`, minutes each);
    # the suite checks the same code at the tiny preset.
    # (eager: the compiled scoring's agreement with it is tests/baselines/test_gqn_nets.py's, a slow test)
    cfg = {"preset": "tiny", **({"compile": False} if cls.kind == "generative" else {})}
    rep = check_localizer(cls, config=cfg if cls.requires_checkpoint else None)
    assert "deterministic" in rep["checks"] and "batch independent" in rep["checks"]


def test_unknown_names_get_suggestions_and_bad_targets_clear_errors() -> None:
    with pytest.raises(LocalizerError, match="did you mean 'nearest_image'"):
        resolve("nearest_imag")
    with pytest.raises(LocalizerError, match="cannot import"):
        resolve("no_such_pkg.mod:Cls")
    with pytest.raises(LocalizerError, match="no file"):
        resolve("missing/file.py:Cls")
    with pytest.raises(LocalizerError, match="not a benchmark.Localizer"):
        resolve("json:JSONDecoder")
    assert resolve(f"{PLUGINS}:Oracle").name == "oracle"
    assert resolve("baselines.uniform:Uniform").name == "uniform"


def test_config_merges_over_defaults_and_refuses_unknown_keys() -> None:
    cls = resolve("nearest_image")
    loc = cls({"temperature": 0.5})
    assert loc.config["temperature"] == 0.5 and loc.config["cells"] == 8
    with pytest.raises(LocalizerError, match="did you mean 'temperature'"):
        cls({"temprature": 0.5})
    with pytest.raises(LocalizerError, match="does not run on 'cuda'"):
        cls(device="cuda")

    class OnGpu(DiscriminativeLocalizer):
        name = "on_gpu"
        devices = ("cpu", "cuda")

        def localize(self, batch):  # type: ignore[no-untyped-def]
            raise NotImplementedError

    assert OnGpu(device="cuda:1").device == "cuda:1"  # the index is kept


def test_the_checker_catches_broken_plugins() -> None:
    for cls_name, msg in (("WrongShape", "shape"), ("NaNs", "NaN"), ("Unnormalized", "not normalized"),
                          ("GenerativeNaN", "NaN"), ("GenerativeImpossible", "-inf for every")):
        with pytest.raises(LocalizerError, match=msg):
            check_localizer(resolve(f"{PLUGINS}:{cls_name}"))

    class Random(DiscriminativeLocalizer):
        name = "random"

        def localize(self, batch):  # type: ignore[no-untyped-def]
            import numpy as np

            from benchmark.belief import PoseBelief

            return PoseBelief.from_logits(xy=np.random.default_rng().normal(size=(batch.size, 100, 100)))

    with pytest.raises(LocalizerError, match="not deterministic"):
        check_localizer(Random)
    # -inf is a valid log-likelihood (a pose ruled out), as long as some candidate of each episode is possible.
    assert "candidate chunking independent" in check_localizer(resolve(f"{PLUGINS}:GenerativeRulesOut"))["checks"]


@pytest.mark.parametrize("cls_name,msg", [("Raises", "raised RuntimeError: boom (episode k5-s1)"),
                                          ("WrongShape", "xy map has shape"),
                                          ("NotABelief", "returned function, not a PoseBelief (episodes k5-s0.."),
                                          ("NaNs", "episode k5-s1: yaw map holds NaN"),
                                          ("Unnormalized", "episode k5-s0: xy map is not normalized"),
                                          ("GenerativeNaN", "episode k5-s1: log_likelihood is NaN or +inf"),
                                          ("GenerativeImpossible", "episode k5-s0: log_likelihood is -inf for every")])
def test_plugin_failures_name_the_plugin_and_episode(bench_data: Path, tmp_path: Path, cls_name: str, msg: str) -> None:
    with pytest.raises(LocalizerError) as e:
        run(BenchConfig(f"{PLUGINS}:{cls_name}", bench_data, out=tmp_path, figures=0))
    assert msg in str(e.value) and "plugin '" in str(e.value)
    assert not list(tmp_path.glob("*/results.json"))


def test_interrupted_run_leaves_no_results_and_resumes(bench_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    log = tmp_path / "calls.log"
    monkeypatch.setenv("MCLOC_TEST_LOG", str(log))
    monkeypatch.setenv("MCLOC_TEST_FAIL", "1")
    with pytest.raises(LocalizerError, match="interrupted"):
        run(BenchConfig(f"{PLUGINS}:Flaky", bench_data, out=tmp_path, batch_size=1, figures=0))
    assert not (tmp_path / "flaky" / "results.json").exists()
    assert (tmp_path / "flaky" / "partial.jsonl").exists()
    monkeypatch.delenv("MCLOC_TEST_FAIL")
    res = json.loads(run(BenchConfig(f"{PLUGINS}:Flaky", bench_data, out=tmp_path, batch_size=1, figures=0)).read_text())
    calls = log.read_text().split()
    assert sorted(calls) == sorted({c for c in calls}) and len(calls) == len(res["episodes"]) == 6
    assert not (tmp_path / "flaky" / "partial.jsonl").exists()
    # Re-running a finished run changes nothing; other arguments into the same folder are refused.
    assert run(BenchConfig(f"{PLUGINS}:Flaky", bench_data, out=tmp_path, batch_size=1, figures=0)).exists()
    assert len(log.read_text().split()) == 6
    from benchmark.harness import BenchError

    with pytest.raises(BenchError, match="other arguments"):
        run(BenchConfig(f"{PLUGINS}:Flaky", bench_data, out=tmp_path, contexts=(5,), figures=0))


def test_a_third_party_package_installed_with_pip(bench_data: Path, tmp_path: Path) -> None:
    """docs/plugins.md's example, installed the way a user would (pip), found through its entry point."""
    import shutil

    src = tmp_path / "plugin"  # a copy: building writes build/ and egg-info next to the sources
    shutil.copytree(REPO / "examples" / "plugin", src, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    from plugins_for_tests import pip_install_env

    env = pip_install_env(src, tmp_path / "site")
    r = subprocess.run([*BENCH, "ls"], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "brightness_match" in r.stdout and "uniform" in r.stdout
    r = subprocess.run([*BENCH, "validate", "--model", "brightness_match"], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "ok: brightness_match" in r.stdout, r.stderr
    r = subprocess.run([*BENCH, "run", "--model", "brightness_match", "--data", str(bench_data), "--out",
                        str(tmp_path / "res"), "--contexts", "5,10", "--quiet", "--figures", "1"],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert "not estimated by this model (not scored): z, pitch" in r.stdout
    res = json.loads((tmp_path / "res" / "brightness_match" / "results.json").read_text())
    assert res["header"]["model"]["config"]["kappa_yaw"] == 4.0
    assert (tmp_path / "res" / "brightness_match" / "table.csv").exists()
    assert len(list((tmp_path / "res" / "brightness_match" / "figures").glob("*.png"))) == 1


def test_cli_errors_exit_2_and_table_merges(bench_data: Path, tmp_path: Path) -> None:
    r = subprocess.run([*BENCH, "run", "--model", "unifrm", "--data", str(bench_data)], capture_output=True, text=True)
    assert r.returncode == 2 and "did you mean 'uniform'" in r.stderr
    r = subprocess.run([*BENCH, "run", "--model", "uniform", "--data", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and "no manifest.json" in r.stderr
    r = subprocess.run([*BENCH, "run", "--model", "uniform", "--data", str(bench_data), "--contexts", "5,x"],
                       capture_output=True, text=True)
    assert r.returncode == 2
    r = subprocess.run([*BENCH, "run", "--model", "uniform", "--data", str(bench_data), "--contexts", "30"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "context size 30" in r.stderr
    r = subprocess.run([*BENCH, "run", "--model", "uniform", "--data", str(bench_data), "--checkpoint",
                        str(tmp_path / "missing.pt")], capture_output=True, text=True)
    assert r.returncode == 2 and "does not exist" in r.stderr
    ck = tmp_path / "weights.pt"
    ck.write_bytes(b"x")
    r = subprocess.run([*BENCH, "run", "--model", "uniform", "--data", str(bench_data), "--checkpoint", str(ck)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "takes no checkpoint" in r.stderr
    r = subprocess.run([*BENCH, "run", "--model", "uniform", "--data", str(bench_data), "--device", "tpu"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--device" in r.stderr
    r = subprocess.run([*BENCH, "validate", "--model", f"{PLUGINS}:NaNs"], capture_output=True, text=True)
    assert r.returncode == 2 and "NaN" in r.stderr
    paths = []
    for m in ("uniform", "context_prior"):
        paths.append(run(BenchConfig(m, bench_data, out=tmp_path / "r", figures=0)))
    r = subprocess.run([*BENCH, "table", *map(str, paths)], capture_output=True, text=True)
    assert r.returncode == 0
    assert "### xy_mse" in r.stdout and "| uniform † |" in r.stdout and "| context_prior † |" in r.stdout  # †: not sandboxed
    assert "k=5 | k=10 | k=20" in r.stdout
