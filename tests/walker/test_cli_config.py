"""mcloc-gen's configuration as a user meets it: preset < --config file < flags, the effective config in the
manifest, messages that name where a bad value came from, and one-line errors (exit 2) for bad files."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from walker.config import GenConfig
from walker.presets import PRESETS, merge, preset
from worldgen.config import ConfigError

CLI = [sys.executable, "-m", "walker.cli"]


def _run(*args: str, cwd: Path | None = None, timeout: int = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd)


def _one_line_error(r: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and r.stderr.strip().count("\n") == 0, r.stderr
    for n in needles:
        assert n in r.stderr, (n, r.stderr)


def test_presets_merge_and_paper_is_the_default_dataset() -> None:
    assert GenConfig.from_dict(preset("paper")) == GenConfig()
    assert GenConfig().scenes == 6000 and GenConfig().n_test == 1000
    tiny = preset("tiny", policy={"swim_prob": 0.5})
    assert tiny["policy"] == {"frames": 12, "swim_prob": 0.5} and PRESETS["tiny"]["policy"] == {"frames": 12}
    assert merge({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}}, {"a": 5}) == {"a": 5}


def test_size_and_render_size_cannot_disagree() -> None:
    with pytest.raises(ConfigError, match=r"render.size \(64\) differs from size \(32\)"):
        GenConfig.from_dict({"size": 32, "render": {"size": 64}})
    assert GenConfig.from_dict({"size": 32, "render": {"size": 32}}).render.size == 32
    assert GenConfig.from_dict({"size": 48}).render.size == 48


def test_file_values_are_kept_unless_a_flag_overrides_them(tmp_path: Path) -> None:
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"seed": 7, "size": 16, "shard_size": 1, "compression": "none",
                               "policy": {"frames": 10}, "prune": {"min_displacement": 2.0}}))
    out = tmp_path / "d"
    r = _run("--preset", "tiny", "--scenes", "2", "--size", "24", "--config", str(cfg), "--out", str(out),
             "--workers", "1", "--quiet")
    assert r.returncode == 0, r.stderr
    man = json.loads((out / "manifest.json").read_text())["config"]
    assert man["seed"] == 7 and man["shard_size"] == 1 and man["compression"] == "none"     # file over preset
    assert man["policy"]["frames"] == 10 and man["prune"]["min_displacement"] == 2.0
    assert man["size"] == 24 and man["render"]["size"] == 24 and man["scenes"] == 2         # flags over file
    assert man["render"]["view_distance"] == PRESETS["tiny"]["render"]["view_distance"]     # preset kept
    assert man["test_fraction"] == PRESETS["tiny"]["test_fraction"]


def test_out_defaults_to_data_and_the_start_message_says_so(tmp_path: Path) -> None:
    r = _run("--preset", "tiny", "--scenes", "1", "--test-fraction", "0", "--workers", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "data" / "manifest.json").exists() and "into data/" in r.stderr


def test_messages_name_the_flag_or_the_config_key(tmp_path: Path) -> None:
    _one_line_error(_run("--scenes", "0", "--out", str(tmp_path / "a")), "--scenes:", "positive integer")
    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"scenes": 0}))
    _one_line_error(_run("--config", str(f), "--out", str(tmp_path / "a")), "config key 'scenes'", str(f))
    f.write_text(json.dumps({"policy": 5}))
    _one_line_error(_run("--config", str(f), "--out", str(tmp_path / "a")), "policy", "mapping")
    f.write_text(json.dumps({"policy": {"frames": 1}}))
    _one_line_error(_run("--config", str(f), "--out", str(tmp_path / "a")), "config key 'policy.frames'")
    _one_line_error(_run("--frames", "1", "--out", str(tmp_path / "a")), "--frames:")
    f.write_text('{"seed": 1')
    _one_line_error(_run("--config", str(f), "--out", str(tmp_path / "a")), "not valid JSON")
    _one_line_error(_run("--backend", "dask", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2", "--out",
                         str(tmp_path / "a")), "--workers has no effect")


def test_unusable_files_and_thresholds_are_one_line_errors(tiny_dataset: Path, tmp_path: Path) -> None:
    base = ["--preset", "tiny", "--workers", "1", "--quiet"]
    copy = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy)
    man = copy / "manifest.json"
    man.write_text(man.read_text()[:100])
    _one_line_error(_run(*base, "--out", str(copy)), "manifest.json", "truncated")
    _one_line_error(_run("verify", "--data", str(copy)), "manifest.json", "truncated")
    _one_line_error(_run("preview", "--data", str(tiny_dataset), "--scene", "99", "--out", str(tmp_path / "p.png")),
                    "--scene 99", "scenes 0..")
    # a truncated work-folder config: the message says how to start over
    work = tmp_path / "w"
    (work / ".work").mkdir(parents=True)
    (work / ".work" / "config.json").write_text('{"config": {"scen')
    _one_line_error(_run(*base, "--out", str(work)), "config.json", "delete the folder")
    # thresholds that reject every walk
    f = tmp_path / "strict.json"
    f.write_text(json.dumps({"prune": {"min_displacement": 10000.0, "max_attempts": 1}}))
    _one_line_error(_run(*base, "--scenes", "1", "--config", str(f), "--out", str(tmp_path / "p")),
                    "attempts were pruned", "prune.min_displacement")


def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from click.testing import CliRunner

    from mcloc import dask_client
    from walker.cli import main

    monkeypatch.setattr(dask_client, "SCHEDULER_TIMEOUT_S", 2)  # the client retries a refused port until then
    r = CliRunner().invoke(main, ["--preset", "tiny", "--quiet", "--backend", "dask", "--scheduler",
                                  "tcp://127.0.0.1:9", "--out", str(tmp_path / "s")])
    assert r.exit_code == 2 and "Traceback" not in r.stderr and r.stderr.strip().count("\n") == 0, r.stderr
    assert "cannot reach the Dask scheduler" in r.stderr


def test_a_work_folder_left_after_the_manifest_is_cleaned_up(tiny_dataset: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy)
    (copy / ".work" / "scenes").mkdir(parents=True)  # a kill after the manifest, before the folder's removal
    (copy / ".work" / "config.json").write_text("{}")
    r = _run("--preset", "tiny", "--workers", "1", "--quiet", "--out", str(copy))
    assert r.returncode == 0 and "nothing to do" in r.stdout, r.stderr
    assert not (copy / ".work").exists()


def test_config_error_carries_its_key() -> None:
    with pytest.raises(ConfigError) as e:
        GenConfig.from_dict({"policy": {"frames": 1}})
    assert e.value.key == "policy.frames" and e.value.exit_code == 2
