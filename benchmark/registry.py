"""Finding localizers: one registry for built-ins and third parties.

A model spec is one of: a registered name (entry-point group ``mcloc.localizers``; the project registers its
own baselines there too), ``package.module:Class``, or ``path/to/file.py:Class``. Entry points load lazily,
only when picked. Unknown names get "did you mean" suggestions; two packages registering one name is an error
when, and only when, that name is asked for (``mcloc-bench ls`` shows the conflict).
"""

from __future__ import annotations

import difflib
import hashlib
import importlib
import importlib.util
import sys
from importlib.metadata import entry_points
from pathlib import Path

from .api import KINDS, Localizer, LocalizerError, check_name

GROUP = "mcloc.localizers"


def registered() -> dict[str, list[str]]:
    """Every registered name with the distinct ``module:Class`` targets claiming it (two or more: a conflict)."""
    found: dict[str, list[str]] = {}
    for ep in entry_points(group=GROUP):
        targets = found.setdefault(ep.name, [])
        if ep.value not in targets:
            targets.append(ep.value)
    return dict(sorted(found.items()))


def _conflict(name: str, targets: list[str]) -> LocalizerError:
    return LocalizerError(f"localizer name {name!r} is registered by more than one package: {', '.join(targets)}; "
                          "uninstall one, or pick one as package.module:Class")


def available() -> dict[str, str]:
    """Registered names and their ``module:Class`` targets (names claimed twice are left out)."""
    return {n: t[0] for n, t in registered().items() if len(t) == 1}


def plugin_module_name(path: Path) -> str:
    """The module name a plugin file is imported under: a function of its resolved path alone, the same in every
    process (it is part of a run's identity, so a rerun resumes; Python's ``hash`` of a string is not)."""
    digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:16]
    return f"mcloc_plugin_{digest}"


def _is_file_target(mod_part: str) -> bool:
    return mod_part.endswith(".py") or "/" in mod_part


def file_target(model: str) -> str | None:
    """The plugin file of a ``path/to/file.py:Class`` spec, as given; None for a name or ``module:Class``."""
    mod_part, _, attr = model.rpartition(":")
    return mod_part if mod_part and attr and _is_file_target(mod_part) else None


def absolute(model: str) -> str:
    """``model`` with a plugin file's path made absolute (for processes that may run in another folder)."""
    path = file_target(model)
    return model if path is None else f"{Path(path).resolve()}:{model.rpartition(':')[2]}"


def _load_target(target: str) -> type:
    mod_part, _, attr = target.rpartition(":")
    if not mod_part or not attr:
        raise LocalizerError(f"model {target!r}: expected NAME, package.module:Class or path/to/file.py:Class")
    if _is_file_target(mod_part):
        path = Path(mod_part)
        if not path.is_file():
            raise LocalizerError(f"model {target!r}: no file {path}")
        mod_name = plugin_module_name(path)
        spec = importlib.util.spec_from_file_location(mod_name, path)
        if spec is None or spec.loader is None or path.suffix != ".py":
            raise LocalizerError(f"model {target!r}: {path} is not a Python file (expected path/to/file.py:Class)")
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module
        try:
            spec.loader.exec_module(module)
        except Exception as e:
            raise LocalizerError(f"model {target!r}: importing {path} failed: {e!r}") from e
    else:
        try:
            module = importlib.import_module(mod_part)
        except ImportError as e:
            raise LocalizerError(f"model {target!r}: cannot import {mod_part} ({e})") from e
    try:
        cls = getattr(module, attr)
    except AttributeError as e:
        raise LocalizerError(f"model {target!r}: {mod_part} has no {attr!r}") from e
    return cls


def resolve(spec: str) -> type[Localizer]:
    """The localizer class named by ``spec``."""
    if ":" in spec:
        cls = _load_target(spec)
    else:
        claims = registered()
        if len(claims.get(spec, [])) > 1:
            raise _conflict(spec, claims[spec])
        names = available()
        if spec not in names:
            close = difflib.get_close_matches(spec, list(names), n=3)
            hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
            raise LocalizerError(f"unknown model {spec!r}{hint}; registered: {', '.join(names) or '(none)'}; "
                                 "or give package.module:Class or path/to/file.py:Class")
        cls = _load_target(names[spec])
    if not (isinstance(cls, type) and issubclass(cls, Localizer)):
        raise LocalizerError(f"model {spec!r} is not a benchmark.Localizer subclass")
    if cls.kind not in KINDS:
        raise LocalizerError(f"model {spec!r}: kind must be one of {KINDS}, got {cls.kind!r}")
    check_name(cls.name, f"model {spec!r}")
    return cls
