"""The second round of bad inputs to ``mcloc-train``: values that would be changed silently are refused, a
second run into the same folder is refused, figure outputs must be PNG files; one line and exit code 2."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from baselines.gqn.cli import main
from mcloc.files import folder_lock

BASE = ["--model", "disc", "--preset", "tiny", "--batch", "4", "--context", "3", "--iterations", "2", "--no-progress"]
CASES = {
    "more validation scenes than the split can spare": ([*BASE, "--val-scenes", "100"], "at most 2 can be held back"),
    "checkpoint a folder": (["sample", "--model", "gen", "--checkpoint", "{tmp}", "--out", "{tmp}/s.png"],
                            "is a folder, not a checkpoint file"),
    "sample --out without .png": (["sample", "--model", "gen", "--out", "{tmp}/d_out"], "must end in .png"),
    "precision unknown": ([*BASE, "--precision", "fp8"], "Invalid value for '--precision'"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_train_input_is_one_line_and_exit_2(case: str, train_data: Path, tmp_path: Path) -> None:
    args, says = CASES[case]
    argv = [a.replace("{tmp}", str(tmp_path)) for a in args] + ["--data", str(train_data)]
    if argv[0] != "sample":
        argv += ["--out", str(tmp_path / "run")]
    r = CliRunner().invoke(main, argv, catch_exceptions=False)
    assert r.exit_code == 2, r.output
    assert says in r.output, r.output
    assert not (tmp_path / "run" / "last.pt").exists() and not (tmp_path / "d_out").exists()


def test_a_second_training_run_into_the_same_out_is_refused(train_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    with folder_lock(out, "mcloc-train"):
        r = CliRunner().invoke(main, [*BASE, "--data", str(train_data), "--val-scenes", "1", "--out", str(out)],
                               catch_exceptions=False)
    assert r.exit_code == 2 and f"another mcloc-train is writing into {out}" in r.output, r.output
    assert not (out / "last.pt").exists() and not (out / "log.jsonl").exists()
