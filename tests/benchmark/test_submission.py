"""The submission flow of docs/plugins.md ("Submitting"), end to end with ``examples/plugin``: the submitter
builds the package and validates it; the maintainer installs it into a fresh environment and scores it in the
sandbox on a hidden split; the results name the package, its version and its code's sha256, and say the run
was sandboxed."""

from __future__ import annotations

import json
import shutil
import site
import subprocess
import sys
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(shutil.which("bwrap") is None, reason="needs bubblewrap (scripts/install.sh)")


def _ok(r: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert r.returncode == 0, (r.stdout[-1500:], r.stderr[-1500:])
    return r


def test_a_submitted_package_is_scored_in_the_sandbox_on_a_hidden_split(tmp_path: Path) -> None:
    run = lambda *a, **kw: _ok(subprocess.run(list(a), capture_output=True, text=True, **kw))  # noqa: E731
    # the submitter: a wheel of the package, validated where it was built
    run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
        "-w", str(tmp_path / "dist"), str(REPO / "examples" / "plugin"))
    wheel = next((tmp_path / "dist").glob("mcloc_example-0.1.0-*.whl"))
    # the maintainer: a fresh environment that sees the benchmark's installation, and the wheel installed in it
    env = tmp_path / "env"
    venv.create(env, with_pip=False)
    py = env / "bin" / "python"
    purelib = Path(_ok(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                                      capture_output=True, text=True)).stdout.strip())
    (purelib / "mcloc-benchmark.pth").write_text(f"import site; site.addsitedir({site.getsitepackages()[0]!r})\n")
    run(sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target", str(purelib), str(wheel))
    validated = run(str(py), "-m", "benchmark.cli", "validate", "--model", "brightness_match", "--sandbox")
    assert validated.stdout.startswith("ok: brightness_match")
    seed = tmp_path / "maintainer" / "seed"
    seed.parent.mkdir()
    run(str(py), "-m", "walker.cli", "--preset", "tiny", "--seed-file", str(seed), "--out", str(tmp_path / "hidden"),
        "--quiet")
    run(str(py), "-m", "benchmark.cli", "run", "--model", "brightness_match", "--data", str(tmp_path / "hidden"),
        "--out", str(tmp_path / "results"), "--sandbox", "--contexts", "5,10", "--figures", "0", "--quiet", cwd=tmp_path)
    header = json.loads((tmp_path / "results" / "brightness_match" / "results.json").read_text())["header"]
    model = header["model"]
    assert (model["package"], model["package_version"]) == ("mcloc-example", "0.1.0")
    assert len(model["code_sha256"]) == 64 and header["sandbox"]["tool"].startswith("bubblewrap")
    assert model["target"] == "mcloc_example.localizer:BrightnessMatch"
