"""The second round of bad inputs to ``mcloc-gen``: sizes that cannot fit are refused before any work, with the
estimate; values of the wrong type are refused; bad output paths are one line, and nothing is left behind."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from walker.cli import main

CASES = {
    # name: (arguments, what the one line must say)
    "scenes beyond the disk": (["--preset", "tiny", "--scenes", "1000000000000"], "GiB on disk"),
    "frames beyond memory": (["--preset", "tiny", "--frames", "1000000000"], "GiB of memory"),
    "seed true": (["--preset", "tiny", "--config", "{cfg}"], "GenConfig.seed must be int like its default 0, got True"),
    "preview --out a json file": (["preview", "--data", "{data}", "--out", "{data}/manifest.json"], "must end in .png"),
    "preview --out /dev/full": (["preview", "--data", "{data}", "--out", "/dev/full"], "must end in .png"),
    "preview --out a device named png": (["preview", "--data", "{data}", "--out", "{dev}"], "is not a regular file"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_gen_input_is_one_line_and_exit_2(case: str, tiny_dataset: Path, tmp_path: Path) -> None:
    args, says = CASES[case]
    cfg = tmp_path / "seed.json"
    cfg.write_text(json.dumps({"seed": True}))
    dev = tmp_path / "dev.png"
    dev.symlink_to("/dev/full")
    before = (tiny_dataset / "manifest.json").read_bytes()
    fill = {"{cfg}": str(cfg), "{dev}": str(dev)}
    argv = [fill.get(a, a).replace("{data}", str(tiny_dataset)) for a in args]
    out = tmp_path / "out"
    if argv[0] != "preview":
        argv += ["--out", str(out), "--quiet"]
    r = CliRunner().invoke(main, argv, catch_exceptions=False)
    assert r.exit_code == 2, r.output
    lines = [x for x in r.output.splitlines() if x.startswith("mcloc-gen: error:")]
    assert len(lines) == 1 and says in lines[0], r.output
    assert not out.exists()                                   # refused before any work: no folder, no .work
    assert (tiny_dataset / "manifest.json").read_bytes() == before
