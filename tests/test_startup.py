"""Start-up: the commands that list, check or score without a network import no torch (about 1.5 s and
300 MB of a process's memory), and the dataset's cached frames are read without it. Every function-level
import of a project module that remains in the packages keeps one of these costs away, and says so."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HEAVY = ("torch", "matplotlib", "distributed", "pyrender", "OpenGL")


def _imported(code: str) -> list[str]:
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))"
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_the_command_line_tools_start_without_torch_or_a_renderer() -> None:
    code = ("import benchmark.cli, walker.cli, baselines.gqn.cli, baselines.gqn.calibrate\n"
            "from benchmark.registry import registered, resolve\n"
            "[resolve(n) for n, t in registered().items() if len(t) == 1]  # what mcloc-bench ls does")
    assert _imported(code) == []


def test_a_learned_plugin_imports_torch_when_it_is_built_not_before() -> None:
    assert _imported("from baselines.learned import GenAtt") == []
    assert _imported("from baselines.learned import GenAtt\nGenAtt()") == ["torch"]


def test_the_cached_frames_are_read_without_torch(tmp_path: Path) -> None:
    data = tmp_path / "d"
    made = subprocess.run([sys.executable, "-m", "walker.cli", "--preset", "tiny", "--quiet", "--out", str(data)],
                          capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    code = (f"from benchmark.episodes import EpisodeSource\nsrc = EpisodeSource({str(data)!r})\n"
            "src.batch(src.specs((5,))[:1])")
    assert _imported(code) == []
