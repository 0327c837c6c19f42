"""Protocol mcloc-loc-v2: nothing of the target reaches a plugin, cheats gain nothing, and the results are
exact, strict and comparable."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmark import check_localizer
from benchmark.api import DiscriminativeLocalizer, LocalizerError
from benchmark.belief import PoseBelief
from benchmark.episodes import POSITION_SCALE, EpisodeBatch, EpisodeSource
from benchmark.harness import BenchConfig, BenchError, make_localizer, run
from benchmark.registry import resolve
from benchmark.results import PartialLog, RunHeader, partial_line

HERE = Path(__file__).parent
PLUGINS = HERE / "plugins_for_tests.py"
BENCH = [sys.executable, "-m", "benchmark.cli"]
sys.path.insert(0, str(HERE))
import plugins_for_tests as pft  # noqa: E402


def test_a_batch_holds_images_context_poses_and_keys_only(bench_data: Path) -> None:
    assert [f.name for f in dataclasses.fields(EpisodeBatch)] == ["context_images", "context_poses", "target_images", "keys"]
    src = EpisodeSource(bench_data)
    specs = src.specs((5,))
    batch = src.batch(specs)
    assert batch.keys == tuple(f"k5-s{s.scene}" for s in specs)
    # The episode frame: context positions average to zero; the truth moved the same way, in 30-block units.
    assert np.allclose(batch.context_poses[..., :3].mean(axis=1), 0.0, atol=1e-12)
    for i, s in enumerate(specs):
        raw = src.data.poses("test", s.scene, raw=True)
        want = (raw[s.target, :3] - raw[list(s.context), :3].mean(0)) / POSITION_SCALE
        assert np.allclose(src.poses([s])[0, -1, :3], want, atol=1e-12)
        assert src.poses([s])[0, -1, 3] == raw[s.target, 3]
        assert np.allclose(batch.context_poses[i], src.poses([s])[0, :-1])


def test_training_examples_are_served_in_the_benchmark_frame(bench_data: Path) -> None:
    import torch

    from walker.labels import to_model_vector
    from walker.torch_data import ContextTargetDataset

    ds = ContextTargetDataset(bench_data, split="test", k=5, seed=0)
    ex, idx = ds[1], ds.frames_for(1)
    assert torch.allclose(ex["context_poses"][:, :3].mean(0), torch.zeros(3), atol=1e-6)
    from benchmark.episodes import EpisodeSpec

    spec = EpisodeSpec(k=5, scene=1, context=tuple(int(i) for i in idx[:-1]), target=int(idx[-1]))
    want = to_model_vector(EpisodeSource(bench_data).poses([spec])[0].astype(np.float32))
    assert np.allclose(ex["target_pose"].numpy(), want[-1], atol=1e-6)
    assert np.allclose(ex["context_poses"].numpy(), want[:-1], atol=1e-6)
    scene = ContextTargetDataset(bench_data, split="test", k=5, seed=0, frame="scene")[1]
    assert not torch.allclose(scene["target_pose"], ex["target_pose"])


def test_the_frame_walker_can_see_a_truth_when_one_is_there() -> None:
    truth = np.array([[0.25, -0.5, 0.0, 33.0, 1.0]])
    holder = {"nested": [truth.copy()]}  # noqa: F841 - a local the walker must find
    assert pft.walk_frames(truth[:, [0, 1, 3]])


@pytest.mark.parametrize("cls_name,search", [("FrameWalker", "full"), ("FrameWalkerGenerative", "coarse")])
def test_frame_walking_plugins_find_nothing(bench_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                            cls_name: str, search: str) -> None:
    log = tmp_path / "found.log"
    monkeypatch.setenv("MCLOC_TEST_LOG", str(log))
    run(BenchConfig(f"{PLUGINS}:{cls_name}", bench_data, out=tmp_path, config={"data": str(bench_data)}, figures=1,
                    search=search))
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    assert lines and all(found == [] for found in lines), lines[:3]


def test_inputs_are_read_only_and_scoring_uses_the_harness_copies(bench_data: Path, tmp_path: Path) -> None:
    with pytest.raises(LocalizerError, match="plugin 'mutator' tried to write into its inputs, which are read-only"):
        run(BenchConfig(f"{PLUGINS}:Mutator", bench_data, out=tmp_path, figures=0))
    forced = json.loads(run(BenchConfig(f"{PLUGINS}:ForcedMutator", bench_data, out=tmp_path, figures=0)).read_text())
    honest = json.loads(run(BenchConfig("uniform", bench_data, out=tmp_path, figures=0)).read_text())
    for k in ("5", "10", "20"):
        assert forced["per_context"][k]["xy_ctx_logmass"] == honest["per_context"][k]["xy_ctx_logmass"]
    with pytest.raises(LocalizerError, match="changed its input batch.context_poses"):
        check_localizer(resolve(f"{PLUGINS}:ForcedMutator"))


def test_a_plugin_that_carries_state_across_searches_is_refused() -> None:
    with pytest.raises(LocalizerError, match="the yaw search's scores change when the other search ran before it"):
        check_localizer(resolve(f"{PLUGINS}:YawRememberer"))
    rep = check_localizer(resolve("nearest_view"))
    assert {"search isolation", "full search", "inputs not mutated", "fresh instances agree"} <= set(rep["checks"])
    quick = check_localizer(resolve("nearest_view"), quick=True)
    assert "full search" in quick["skipped"] and "search isolation" in quick["checks"]


def test_each_search_gets_its_own_encode(bench_data: Path, tmp_path: Path) -> None:
    from benchmark.api import GenerativeLocalizer

    calls: list[int] = []

    class Counting(GenerativeLocalizer):
        name = "counting"

        def encode(self, batch):  # type: ignore[no-untyped-def]
            calls.append(batch.size)
            return None

        def log_likelihood(self, state, batch, poses):  # type: ignore[no-untyped-def]
            return -np.sum(poses[..., :2] ** 2, -1)

    from benchmark.calls import Caller
    from benchmark.checker import synthetic_batch
    from benchmark.search import conditioning_of

    batch, truth = synthetic_batch(4)
    Caller(Counting(), "coarse").output(batch, conditioning_of(truth))
    assert calls == [4, 4]


def test_incomplete_plugins_fail_at_construction() -> None:
    class NoLocalize(DiscriminativeLocalizer):
        name = "no_localize"

    with pytest.raises(TypeError, match="abstract"):
        NoLocalize()
    with pytest.raises(LocalizerError, match="cannot be constructed"):
        check_localizer(NoLocalize)


def test_names_that_are_paths_are_refused(tmp_path: Path) -> None:
    f = tmp_path / "bad.py"
    f.write_text("from baselines.uniform import Uniform\nclass Up(Uniform):\n    name = '..'\n")
    with pytest.raises(LocalizerError, match="name must be"):
        resolve(f"{f}:Up")
    with pytest.raises(LocalizerError, match="name must be"):
        check_localizer(type("Slash", (pft.Raises,), {"name": "a/b"}))


def test_recall_thresholds_count_whole_cell_errors_exactly() -> None:
    from benchmark.metrics import aggregate, score_batch

    def peaked(i: int, j: int, yaw_cell: int) -> PoseBelief:
        xy = np.full((1, 100, 100), -50.0)
        xy[0, i, j] = 0.0
        yaw = np.full((1, 360), -50.0)
        yaw[0, yaw_cell] = 0.0
        return PoseBelief.from_logits(xy=xy, yaw=yaw)

    truth = np.array([[-0.99 + 0.02 * 10, -0.99 + 0.02 * 10, 0, -179.5 + 100, 0]])  # cell (10, 10), yaw cell 100
    ctx = np.zeros((1, 1, 5))
    # 3-4-5: exactly 5 cells = 2 blocks at 0.4 blocks per cell; (5, 1) is just over. Yaw: exactly 5 cells.
    on = score_batch(peaked(13, 14, 105), truth, ctx, 20.0)
    off = score_batch(peaked(15, 11, 106), truth, ctx, 20.0)
    assert on[0]["pos_err_blocks"] == pytest.approx(2.0, abs=1e-12) and on[0]["yaw_err_deg"] == 5.0
    agg_on, agg_off = aggregate(on), aggregate(off)
    assert agg_on["recall_pos_2b"]["value"] == 1.0 and agg_on["recall_yaw_5deg"]["value"] == 1.0
    assert agg_off["recall_pos_2b"]["value"] == 0.0 and agg_off["recall_yaw_5deg"]["value"] == 0.0
    # Every offset of a whole number of cells equal to the threshold counts, however the float rounds.
    for di, dj in ((5, 0), (0, 5), (4, 3), (-3, -4), (-5, 0)):
        s = score_batch(peaked(50 + di, 50 + dj, 0), np.array([[-0.99 + 0.02 * 50, -0.99 + 0.02 * 50, 0, 0, 0]]), ctx, 20.0)
        assert aggregate(s)["recall_pos_2b"]["value"] == 1.0, (di, dj)


def test_a_log_probability_of_minus_inf_is_floored_and_the_file_is_strict_json(bench_data: Path, tmp_path: Path) -> None:
    from benchmark.metrics import LOGP_FLOOR

    path = run(BenchConfig(f"{PLUGINS}:GenerativeRulesOut", bench_data, out=tmp_path, figures=0, search="coarse"))

    def refuse(token: str) -> None:
        raise AssertionError(f"non-strict JSON token {token}")

    res = json.loads(path.read_text(), parse_constant=refuse)
    floored = [e for e in res["episodes"] if e["xy_logp_true"] == LOGP_FLOOR]
    counted = sum(res["per_context"][k]["xy_logp"]["floored"] for k in res["per_context"])
    assert counted == len(floored)
    assert all(np.isfinite(res["per_context"][k]["xy_logp"]["ci95"]).all() for k in res["per_context"])


def test_a_corrupted_shard_is_refused_by_name_and_no_cache_temp_is_left(bench_data: Path, tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    data = tmp_path / "data"
    shutil.copytree(bench_data, data)
    shard = sorted(data.glob("test-*.h5"))[0]
    blob = bytearray(shard.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    shard.write_bytes(bytes(blob))
    from walker.shards import ShardError

    with pytest.raises(ShardError, match=f"shard {shard} is corrupted"):
        run(BenchConfig("uniform", data, out=tmp_path / "r", figures=0))
    r = subprocess.run([*BENCH, "--model", "uniform", "--data", str(data), "--out", str(tmp_path / "r")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "is corrupted" in r.stderr
    # A cache build that fails leaves no temporary file behind.
    import walker.checks as cache

    cache_root = tmp_path / "cache"
    monkeypatch.setenv("MCLOC_CACHE", str(cache_root))

    def boom(*a: object) -> None:
        raise RuntimeError("disk full")

    monkeypatch.setattr(cache, "block_sums", boom)
    src = EpisodeSource(bench_data, image_size=16)
    with pytest.raises(RuntimeError, match="disk full"):
        src.batch(src.specs((5,))[:1])
    assert not list(cache_root.glob("*.tmp"))


def test_resume_truncates_a_cut_last_line(bench_data: Path, tmp_path: Path) -> None:
    first = json.loads(run(BenchConfig("uniform", bench_data, out=tmp_path / "a", figures=0)).read_text())
    part = tmp_path / "b" / "uniform" / "partial.jsonl"
    part.parent.mkdir(parents=True)
    lines = [json.dumps(first["header"])] + [partial_line(json.dumps(e)) for e in first["episodes"][:2]]
    part.write_text("\n".join(lines) + "\n" + partial_line(json.dumps(first["episodes"][2]))[:40])  # a kill mid-line
    again = json.loads(run(BenchConfig("uniform", bench_data, out=tmp_path / "b", figures=0)).read_text())
    assert again["episodes"] == first["episodes"] and again["timing"]["episodes_scored_now"] == len(first["episodes"]) - 2
    # one part, its time is the run's; a log written without its times: the earlier parts' time is not known
    assert first["timing"]["parts"] == 1 and first["timing"]["total_s_all_parts"] == first["timing"]["total_s"]
    assert again["timing"]["parts"] is None and again["timing"]["total_s_all_parts"] is None


def test_a_part_stopped_before_its_first_batch_still_counts(bench_data: Path, tmp_path: Path) -> None:
    """A stop can land between a batch's lines and their times, or before any batch: the part that opened the
    log is counted all the same (its seconds up to the opening, at least), so parts never goes unknown."""
    first = json.loads(run(BenchConfig("uniform", bench_data, out=tmp_path / "a", figures=0)).read_text())
    header = RunHeader.from_json(first["header"])
    path = tmp_path / "b" / "partial.jsonl"
    path.parent.mkdir()
    (tmp_path / "b" / "partial.time.json").write_text('{"seconds": 1e6, "parts": 7}')  # another run's, left behind
    started = time.perf_counter() - 1.0  # this part began a second ago
    PartialLog(path, header, started=started).close()  # stopped before its first batch
    log = PartialLog(path, header)  # the same run, resumed
    assert log.parts == 2 and log.earlier_s is not None and 1.0 <= log.earlier_s < 1e6
    assert log.all_parts_s(0.5) == log.earlier_s + 0.5


def test_same_run_is_recognized_by_fingerprint_not_path(bench_data: Path, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    path = run(BenchConfig("uniform", bench_data, out=tmp_path, figures=0))
    before = path.read_text()
    monkeypatch.chdir(bench_data.parent)
    assert run(BenchConfig("uniform", Path("..") / bench_data.parent.name / bench_data.name, out=tmp_path, figures=0)) == path
    assert path.read_text() == before


def test_results_carry_the_schema_and_tables_refuse_mixed_runs(bench_data: Path, tmp_path: Path) -> None:
    from benchmark.results import Results

    a = run(BenchConfig("uniform", bench_data, out=tmp_path / "a", figures=0))
    b = run(BenchConfig("context_prior", bench_data, out=tmp_path / "a", figures=0))
    c = run(BenchConfig("nearest_view", bench_data, out=tmp_path / "c", figures=0, seed=1, search="coarse"))
    res = Results.load(a)
    assert res.header.protocol == "mcloc-loc-v2" and res.header.model.target == "baselines.uniform:Uniform"
    assert res.header.model.package == "mcloc" and res.metrics["xy_logp"]["higher_is_better"] is True
    assert res.header.model.package_version == importlib.metadata.version("mcloc")
    assert res.metrics["xy_mse"]["higher_is_better"] is False and res.created[:4].isdigit()
    r = subprocess.run([*BENCH, "table", str(a), str(b)], capture_output=True, text=True)
    assert r.returncode == 0 and "| context_prior † |" in r.stdout  # †: not sandboxed
    r = subprocess.run([*BENCH, "table", str(a), str(c)], capture_output=True, text=True)
    assert r.returncode == 2 and "not comparable" in r.stderr and "seed=1" in r.stderr
    r = subprocess.run([*BENCH, "table", str(a), str(c), "--allow-mixed"], capture_output=True, text=True)
    assert r.returncode == 0 and "| nearest_view (coarse) [seed=1] † |" in r.stdout  # search: generative runs only
    bogus = tmp_path / "bogus.json"
    bogus.write_text('{"hello": 1}')
    r = subprocess.run([*BENCH, "table", str(bogus)], capture_output=True, text=True)
    assert r.returncode == 2 and "not an mcloc-bench results file" in r.stderr


def test_the_used_by_command_runs_without_a_subcommand(bench_data: Path, tmp_path: Path) -> None:
    os.symlink(bench_data, tmp_path / "data")
    r = subprocess.run([*BENCH, "--model", "uniform", "--quiet", "--figures", "0"], capture_output=True, text=True,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "results" / "uniform" / "results.json").exists()
    r = subprocess.run([*BENCH, "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "mcloc-bench --model nearest_image" in r.stdout


def test_a_name_claimed_twice_fails_only_when_asked_for(tmp_path: Path) -> None:
    pkg = tmp_path / "clash"
    (pkg / "clash_pkg").mkdir(parents=True)
    (pkg / "clash_pkg" / "__init__.py").write_text("from baselines.uniform import Uniform as Other\n")
    (pkg / "pyproject.toml").write_text('[project]\nname = "clash"\nversion = "0.1"\n'
                                        '[project.entry-points."mcloc.localizers"]\nuniform = "clash_pkg:Other"\n'
                                        '[tool.setuptools]\npackages = ["clash_pkg"]\n')
    env = pft.pip_install_env(pkg, tmp_path / "site")
    r = subprocess.run([*BENCH, "ls"], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "(conflict)" in r.stdout and "context_prior" in r.stdout
    r = subprocess.run([*BENCH, "validate", "--model", "context_prior", "--quick"], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([*BENCH, "validate", "--model", "uniform"], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "registered by more than one package" in r.stderr


def test_make_localizer_keeps_the_cuda_index_and_refuses_bad_devices() -> None:
    with pytest.raises(BenchError, match="--device must be"):
        make_localizer("uniform", device="cuda:x")
    with pytest.raises(BenchError, match="--device must be"):
        make_localizer("uniform", device="cpu:0")
    with pytest.raises(BenchError, match="--device must be"):
        make_localizer("uniform", device="cuda:\u00b2")


def test_a_library_run_refuses_context_sizes_as_the_cli_does(bench_data: Path, tmp_path: Path) -> None:
    """BenchConfig from Python, not from --contexts text: the same rule, checked before anything is written."""
    for ks, want in (((), "must be positive integers"), ((5, 0), "must be positive integers, got 5,0"),
                     ((-5,), "must be positive integers"), ((10, 5, 10), "names a context size twice: 10,5,10")):
        with pytest.raises(BenchError, match=want):
            run(BenchConfig("uniform", bench_data, out=tmp_path, figures=0, contexts=ks))
    assert not list(tmp_path.iterdir())


def test_prebuilt_full_search_candidates_score_as_built_on_the_fly(bench_data: Path, tmp_path: Path) -> None:
    """The harness builds a full search's candidates ahead (in its loader thread); the maps must be those of
    the plain grid search over the same episodes."""
    import json

    from baselines.nearest_view import NearestView
    from benchmark.metrics import score_batch
    from benchmark.search import grid_search

    path = run(BenchConfig("nearest_view", bench_data, out=tmp_path / "r", figures=0, contexts=(5,), search="full"))
    got = json.loads(Path(path).read_text())["episodes"]
    src = EpisodeSource(bench_data)
    specs = src.specs((5,))
    poses = src.poses(specs)
    belief = grid_search(NearestView(), src.batch(specs), poses[:, -1], "full")
    want = score_batch(belief, poses[:, -1], poses[:, :-1], src.describe()["position_scale"])
    assert [g["xy_logp_true"] for g in got] == pytest.approx([w["xy_logp_true"] for w in want], abs=1e-9)
    assert [g["yaw_est"] for g in got] == [w["yaw_est"] for w in want]


def test_the_package_of_a_plugin_class_is_its_distribution_or_none() -> None:
    from baselines.nearest_view import NearestView
    from benchmark.plugins import package_of

    assert package_of(NearestView) == ("mcloc", importlib.metadata.version("mcloc"))
    assert package_of(np.ndarray) == ("numpy", np.__version__)      # no entry point: found by its files
    loose = type("Loose", (), {"__module__": "mcloc_plugin_123"})     # a file.py:Class plugin
    assert package_of(loose) == (None, None)


def test_two_openers_of_a_missing_frame_cache_build_it_once(bench_data: Path, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """The Dask workers of a run, or two users' runs, start together on a new dataset: one builds the cache, the
    other waits for it and maps the same file."""
    import threading

    import walker.checks as cache

    monkeypatch.setenv("MCLOC_CACHE", str(tmp_path))
    src = EpisodeSource(bench_data, image_size=16)
    builds: list[str] = []
    inside, second = threading.Event(), threading.Event()
    real = cache._build

    def build(*a: Any) -> None:
        builds.append(threading.current_thread().name)
        if len(builds) == 1:
            inside.set()
            second.wait(1.0)  # an opener that did not wait for this build would start its own meanwhile
        else:
            second.set()
        real(*a)

    monkeypatch.setattr(cache, "_build", build)
    got: dict[str, Any] = {}

    def open_cache(name: str) -> None:
        got[name] = cache.split_cache(src.data, src.fingerprint, "test", 16)

    first = threading.Thread(target=open_cache, args=("first",), name="first")
    first.start()
    assert inside.wait(30)
    other = threading.Thread(target=open_cache, args=("other",), name="other")
    other.start()
    first.join()
    other.join()
    assert builds == ["first"]
    assert np.array_equal(got["first"], got["other"]) and got["other"].shape[-1] == 16
