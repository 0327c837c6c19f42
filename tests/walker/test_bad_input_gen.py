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
    "preview --out a png mcloc did not write": (["preview", "--data", "{data}", "--out", "{png}"],
                                                "is not a figure that mcloc wrote"),
    "config /dev/zero": (["--preset", "tiny", "--config", "/dev/zero"], "is larger than 64 MiB"),
    "config nested deeply": (["--preset", "tiny", "--config", "{deep}"], "nested too deeply"),
    **{f"scheduler {a!r}": (["--preset", "tiny", "--backend", "dask", "--scheduler", a],
                            "is not a Dask scheduler address") for a in ("bad", "", "http://127.0.0.1:8787", "tcp://[::1")},
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_gen_input_is_one_line_and_exit_2(case: str, tiny_dataset: Path, tmp_path: Path) -> None:
    args, says = CASES[case]
    cfg = tmp_path / "seed.json"
    cfg.write_text(json.dumps({"seed": True}))
    dev = tmp_path / "dev.png"
    dev.symlink_to("/dev/full")
    before = (tiny_dataset / "manifest.json").read_bytes()
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100000)
    png = tmp_path / "photo.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))   # a PNG of someone else's
    fill = {"{cfg}": str(cfg), "{dev}": str(dev), "{deep}": str(deep), "{png}": str(png)}
    png_before = png.read_bytes()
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
    assert png.read_bytes() == png_before


def test_preview_replaces_its_own_figure(tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "p.png"
    for _ in range(2):
        r = CliRunner().invoke(main, ["preview", "--data", str(tiny_dataset), "--out", str(out)],
                               catch_exceptions=False)
        assert r.exit_code == 0, r.output
