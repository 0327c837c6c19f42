"""Project rule, kept by grep: nothing a user downloads or copies is unpickled. No pickle loads, no
``torch.load`` without ``weights_only=True``, no ``np.load`` with ``allow_pickle=True``."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("worldgen", "walker", "benchmark", "baselines", "perf", "scripts", "tests")
FORBIDDEN = [
    (re.compile(r"\bpickle\.loads?\(|\bcPickle\b|\bdill\.load"), "pickle load"),
    (re.compile(r"np\.load\([^)]*allow_pickle\s*=\s*True"), "np.load with allow_pickle=True"),
    (re.compile(r"weights_only\s*=\s*False"), "torch.load with weights_only=False"),
]
# Unpickling allowed where the bytes never come from a file: path -> why.
PICKLE_OK = {"benchmark/pipeline.py": "messages between the harness's own two processes, in memory"}


def _calls(text: str, name: str) -> list[str]:
    """The argument text of each ``name(...)`` call (balanced parentheses)."""
    out = []
    for m in re.finditer(re.escape(name) + r"\(", text):
        depth, i = 1, m.end()
        while depth and i < len(text):
            depth += {"(": 1, ")": -1}.get(text[i], 0)
            i += 1
        out.append(text[m.end():i - 1])
    return out


def test_no_unsafe_loading_anywhere_in_the_project() -> None:
    bad = []
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            if path == Path(__file__).resolve():
                continue
            text = path.read_text()
            for rx, what in FORBIDDEN:
                if rx.search(text) and not (what == "pickle load" and path.relative_to(ROOT).as_posix() in PICKLE_OK):
                    bad.append(f"{path.relative_to(ROOT)}: {what}")
            for args in _calls(text, "torch.load"):
                if not re.search(r"weights_only\s*=\s*True", args):
                    bad.append(f"{path.relative_to(ROOT)}: torch.load without weights_only=True")
    assert not bad, "unsafe loading: " + "; ".join(bad)
