"""The environment is the one constraints.txt pins: every package at its tested version (scripts/install.sh
installs with it; scripts/lock.sh updates it)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

LOCK = Path(__file__).resolve().parents[1] / "constraints.txt"


def _pins() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, ver = line.partition("==")
            assert ver, f"constraints.txt: {line!r} is not an exact pin"
            pins[name] = ver
    return pins


def test_every_package_is_at_its_pinned_version() -> None:
    pins = _pins()
    assert {"numpy", "h5py", "pillow", "PyOpenGL", "pyrender2", "torch"} <= set(pins)
    wrong = {}
    for name, want in pins.items():
        try:
            got = version(name).split("+")[0]  # torch's local label (+cpu) is the build, not the version
        except PackageNotFoundError:
            got = "absent"
        if got != want:
            wrong[name] = (got, want)
    assert wrong == {}, f"installed (got, pinned): {wrong}; reinstall with bash scripts/install.sh"
