"""The second round of bad inputs to ``mcloc-train``: values that would be changed silently are refused, a
second run into the same folder is refused, figure outputs must be PNG files; one line and exit code 2."""

from __future__ import annotations

import json
import struct
import zipfile
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from baselines.gqn.cli import main
from mcloc.files import folder_lock

BASE = ["--model", "disc", "--preset", "tiny", "--batch", "4", "--context", "3", "--iterations", "2", "--no-progress"]
CASES = {
    "more validation scenes than the split can spare": ([*BASE, "--val-scenes", "100"], "so from 1 to 2 can be held back"),
    "checkpoint a folder": (["sample", "--model", "gen", "--checkpoint", "{tmp}", "--out", "{tmp}/s.png"],
                            "is a folder, not a checkpoint file"),
    "sample --out without .png": (["sample", "--model", "gen", "--out", "{tmp}/d_out"], "must end in .png"),
    "precision unknown": ([*BASE, "--precision", "fp8"], "Invalid value for '--precision'"),
    "val-scenes 0": ([*BASE, "--val-scenes", "0"], "--val-scenes must be >= 1"),
    "seed -1": ([*BASE, "--seed", "-1"], "--seed must be in [0, 2^63)"),
    "threads -1": ([*BASE, "--threads", "-1"], "--threads must be >= 0"),
    "lr inf": ([*BASE, "--lr", "inf"], "--lr must be in (0, 1.0]"),
    "lr 1e308": ([*BASE, "--lr", "1e308"], "--lr must be in (0, 1.0]"),
    "calibrate --out a manifest": (["calibrate", "{tmp}/none.pt", "--out", "{data}/manifest.json"],
                                   "is not a calibration that mcloc-train calibrate wrote"),
    "calibrate --out under /proc": (["calibrate", "{tmp}/none.pt", "--out", "/proc/mcloc/c.json"],
                                    "cannot create the folder"),
    "calibrate --contexts with a superscript digit": (["calibrate", "{tmp}/none.pt", "--contexts", "5,\u00b2", "--out",
                                                     "{tmp}/c.json"], "comma-separated positive integers"),
    "calibrate --contexts twice": (["calibrate", "{tmp}/none.pt", "--contexts", "5,5", "--out", "{tmp}/c.json"],
                                   "names a context size twice"),
    "calibrate --contexts with an empty item": (["calibrate", "{tmp}/none.pt", "--contexts", "5,,10", "--out",
                                                 "{tmp}/c.json"], "comma-separated positive integers"),
    "curves of a folder without a log": (["curves", "{tmp}", "--out", "{tmp}/c.png"], "is not an mcloc-train run"),
    "curves of a corrupt log": (["curves", "{corrupt}", "--out", "{tmp}/c.png"], "line 2: not valid JSON"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_train_input_is_one_line_and_exit_2(case: str, train_data: Path, tmp_path: Path) -> None:
    args, says = CASES[case]
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "log.jsonl").write_text('{"iteration": 1, "loss": 2.0}\n{"iteration": 2, "lo\n')
    manifest = (train_data / "manifest.json").read_bytes()
    argv = [a.replace("{tmp}", str(tmp_path)).replace("{data}", str(train_data)).replace("{corrupt}", str(corrupt))
            for a in args]
    if argv[0] not in ("calibrate", "curves"):
        argv += ["--data", str(train_data)]
    if argv[0] not in ("sample", "calibrate", "curves"):
        argv += ["--out", str(tmp_path / "run")]
    r = CliRunner().invoke(main, argv, catch_exceptions=False)
    assert r.exit_code == 2, r.output
    lines = [x for x in r.output.splitlines() if "error" in x.lower()]
    assert len(lines) == 1 and says in lines[0], r.output
    left = [p.name for p in (tmp_path / "run").glob("[!.]*")] if (tmp_path / "run").exists() else []
    assert not left and not (tmp_path / "d_out").exists()   # no config.json, log or checkpoint left behind
    assert (train_data / "manifest.json").read_bytes() == manifest


def test_a_second_training_run_into_the_same_out_is_refused(train_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    with folder_lock(out, "mcloc-train"):
        r = CliRunner().invoke(main, [*BASE, "--data", str(train_data), "--val-scenes", "1", "--out", str(out)],
                               catch_exceptions=False)
    assert r.exit_code == 2 and f"another mcloc-train is writing into {out}" in r.output, r.output
    assert not (out / "last.pt").exists() and not (out / "log.jsonl").exists()


def _run_of(train_data: Path, out: Path, *more: str) -> Path:
    r = CliRunner().invoke(main, [*BASE, "--data", str(train_data), "--out", str(out), *more], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return out


def test_the_validation_default_fits_a_small_dataset(train_data: Path, tmp_path: Path) -> None:
    run = _run_of(train_data, tmp_path / "run")     # 4 train scenes: the default holds back 2, not 100
    assert json.loads((run / "config.json").read_text())["val_scenes"] == 2


def _flip(path: Path, at: int, n: int) -> None:
    b = bytearray(path.read_bytes())
    for i in range(at, at + n):
        b[i] ^= 0x55
    path.write_bytes(bytes(b))


def _tensor_bytes_at(path: Path) -> int:
    """Where the first tensor's bytes start inside a checkpoint's zip (its local header, then the data)."""
    with zipfile.ZipFile(path) as z:
        info = next(i for i in z.infolist() if "/data/" in i.filename)
    with open(path, "rb") as f:
        f.seek(info.header_offset + 26)
        name_len, extra_len = struct.unpack("<HH", f.read(4))
    return info.header_offset + 30 + name_len + extra_len


def test_a_corrupted_checkpoint_is_refused_by_resume_and_calibrate(train_data: Path, tmp_path: Path) -> None:
    run = _run_of(train_data, tmp_path / "run")
    ck = run / "last.pt"
    before_log = (run / "log.jsonl").read_bytes()
    _flip(ck, _tensor_bytes_at(ck), 40)
    r = CliRunner().invoke(main, [*BASE, "--data", str(train_data), "--out", str(run), "--iterations", "4",
                                  "--resume"], catch_exceptions=False)
    assert r.exit_code == 2 and f"checkpoint {ck} is corrupted" in r.output, r.output
    assert (run / "log.jsonl").read_bytes() == before_log
    r = CliRunner().invoke(main, ["calibrate", str(ck), "--out", str(tmp_path / "c.json")], catch_exceptions=False)
    assert r.exit_code == 2 and "is corrupted" in r.output and not (tmp_path / "c.json").exists(), r.output


def test_a_run_whose_loss_turns_non_finite_stops_with_exit_2(train_data: Path, tmp_path: Path) -> None:
    from baselines.gqn import checkpoint

    run = _run_of(train_data, tmp_path / "run")
    blob = checkpoint.load(run / "last.pt")
    model = {k: (torch.full_like(v, float("nan")) if v.is_floating_point() else v) for k, v in blob["model"].items()}
    checkpoint.save(run / "last.pt", model, blob["config"], blob["iteration"], blob["optimizer"], blob["extra"])
    r = CliRunner().invoke(main, [*BASE, "--data", str(train_data), "--out", str(run), "--iterations", "4",
                                  "--resume"], catch_exceptions=False)
    assert r.exit_code == 2 and "the loss is not finite at iteration 3" in r.output, r.output
    assert checkpoint.load(run / "last.pt")["iteration"] == 2       # the checkpoint before it is kept


def test_bundle_refuses_to_replace_weights_and_a_diverged_run(train_data: Path, tmp_path: Path) -> None:
    run = _run_of(train_data, tmp_path / "run")
    out = tmp_path / "w"
    argv = ["bundle", str(run), "--dataset-command", "x", "--out", str(out)]
    assert CliRunner().invoke(main, argv, catch_exceptions=False).exit_code == 0
    first = (out / "disc-tiny.pt").read_bytes()
    r = CliRunner().invoke(main, argv, catch_exceptions=False)
    assert r.exit_code == 2 and "already holds disc-tiny.pt; pass --force" in r.output, r.output
    assert (out / "disc-tiny.pt").read_bytes() == first
    assert CliRunner().invoke(main, [*argv, "--force"], catch_exceptions=False).exit_code == 0
    rows = (run / "log.jsonl").read_text().splitlines()
    rows[-1] = json.dumps({**json.loads(rows[-1]), "loss": float("nan")})
    (run / "log.jsonl").write_text("\n".join(rows) + "\n")
    r = CliRunner().invoke(main, [*argv[:-1], str(tmp_path / "w2")], catch_exceptions=False)
    assert r.exit_code == 2 and "last logged loss is nan" in r.output and not (tmp_path / "w2" / "disc-tiny.pt").exists()


@pytest.mark.parametrize("where,says", [("{tmp}/empty", "is a file, not a folder"), ("/dev/full", "is a file, not a folder"),
                                        ("/proc/mcloc", "cannot create the folder")])
def test_bundle_out_that_cannot_take_it_is_one_line(where: str, says: str, train_data: Path, tmp_path: Path) -> None:
    run = _run_of(train_data, tmp_path / "run")
    (tmp_path / "empty").touch()
    r = CliRunner().invoke(main, ["bundle", str(run), "--dataset-command", "x", "--out", where.replace("{tmp}", str(tmp_path))],
                           catch_exceptions=False)
    assert r.exit_code == 2 and says in r.output and len(r.output.strip().splitlines()) == 1, r.output


def test_a_new_run_does_not_replace_a_config_it_did_not_write(train_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "config.json").write_text('{"my": "settings"}\n')
    r = CliRunner().invoke(main, [*BASE, "--data", str(train_data), "--out", str(out)], catch_exceptions=False)
    assert r.exit_code == 2 and "is not the config of an mcloc-train run" in r.output, r.output
    assert (out / "config.json").read_text() == '{"my": "settings"}\n' and not (out / "log.jsonl").exists()


def test_curves_of_a_diverged_run_is_drawn(train_data: Path, tmp_path: Path) -> None:
    run = tmp_path / "gen"
    run.mkdir()
    rows = [{"iteration": i, "loss": v, "bits_per_dim": v, "sigma": 0.3, "kl": v, "kl_0": v}
            for i, v in ((1, 3.0), (2, 2.0), (3, float("nan")))]
    (run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    r = CliRunner().invoke(main, ["curves", str(run), "--out", str(tmp_path / "c.png")], catch_exceptions=False)
    assert r.exit_code == 0 and (tmp_path / "c.png").is_file(), r.output
