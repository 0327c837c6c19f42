"""Building a plugin and saying what it is: the lowest floor of the benchmark's execution core.

:func:`make_localizer` resolves a model spec (:mod:`benchmark.registry`) and builds it with its config, device
and checkpoint; :func:`describe` is what a run records of that instance; :class:`PluginSpec` is how a plugin
host (:mod:`benchmark.hosts`) builds its own copy. The defaults that depend on the plugin's kind and device
(episodes per call, search processes) live here too, for the harness and both backends.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import sys
from dataclasses import dataclass, replace
from importlib.metadata import PackageNotFoundError, entry_points, packages_distributions, version
from pathlib import Path
from typing import Any

from mcloc.devices import check_device
from mcloc.errors import McLocError
from mcloc.files import not_a_file
from walker.shards import sha256

from .api import Localizer, LocalizerError
from .registry import GROUP, resolve
from .results import ModelInfo


class BenchError(McLocError):
    """Bad arguments or an output folder holding another run (the CLI exits with code 2)."""


DISCRIMINATIVE_BATCH = 16
GENERATIVE_BATCH_GPU = 4


@dataclass(frozen=True)
class PluginSpec:
    """How a host builds its instance: what :func:`make_localizer` takes, the config as the run records it."""

    model: str
    config: dict[str, Any]
    device: str
    checkpoint: str | None


def package_of(cls: type) -> tuple[str | None, str | None]:
    """The installed distribution providing ``cls``'s module, and its version (None for a loose file)."""
    top = cls.__module__.split(".")[0]
    # a registered plugin's entry point names its distribution (fast): the one naming this class, else one
    # from the same top-level package
    mine = f"{cls.__module__}:{cls.__qualname__}"
    same = [ep for ep in entry_points(group=GROUP) if ep.dist is not None and ep.value.split(".")[0].split(":")[0] == top]
    if same:
        ep = next((e for e in same if e.value == mine), same[0])
        return ep.dist.name, ep.dist.version
    dists = packages_distributions().get(top)  # reads every installed distribution's file list (~0.1 s)
    if not dists:
        return None, None
    try:
        return dists[0], version(dists[0])
    except PackageNotFoundError:
        return dists[0], None


def code_sha256(cls: type) -> str | None:
    """A sha256 of the plugin's code: its file for a file plugin, else every file of its top-level package's
    folders (by path and content; bytecode caches left out). Part of a run's identity, so that a resume with
    changed plugin code is refused. None where the code is not in files (a class made at run time)."""
    module = sys.modules.get(cls.__module__)
    origin = getattr(module, "__file__", None)
    top = sys.modules.get(cls.__module__.split(".")[0])
    folders = [str(p) for p in getattr(top, "__path__", None) or []]  # a package's folders; a plain module has none
    h = hashlib.sha256()
    if not folders:
        if origin is None or not os.path.isfile(origin):
            return None
        h.update(Path(origin).read_bytes())
        return h.hexdigest()
    for folder in sorted(folders):
        for root, dirs, files in os.walk(folder):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            for name in sorted(files):
                if name.endswith((".pyc", ".pyo")):
                    continue
                path = os.path.join(root, name)
                h.update(os.path.relpath(path, folder).encode() + b"\0")
                h.update(hashlib.sha256(Path(path).read_bytes()).digest())
    return h.hexdigest()


def make_localizer(model: str, config: dict[str, Any] | None = None, device: str = "cpu",
                   checkpoint: Path | str | None = None) -> Localizer:
    """Resolve ``model`` (name, module:Class or file.py:Class) and build it with ``config`` on ``device``
    (``cuda:N`` keeps its index)."""
    check_device(device, BenchError)
    try:
        cls = resolve(model)
        loc = cls(config=config, device=device)
    except TypeError as e:
        if inspect.isabstract(cls):
            raise LocalizerError(f"model {model!r} is incomplete: {e}") from e
        raise
    except SystemExit as e:  # a plugin's sys.exit(0) would end the run as if it had succeeded
        raise LocalizerError(f"model {model!r} raised SystemExit({e}) while it was imported or built: a plugin "
                             "must not exit the run") from None
    if checkpoint is None:
        checkpoint = loc.default_checkpoint()
        if checkpoint is None and cls.requires_checkpoint:
            raise BenchError(cls.checkpoint_help())
    elif why := not_a_file(checkpoint, "checkpoint file"):
        raise BenchError(f"--checkpoint {checkpoint} {why}")
    if checkpoint is not None:
        loc.load_checkpoint(Path(checkpoint))
        loc.checkpoint_path = Path(checkpoint)
    return loc


def build(spec: PluginSpec) -> Localizer:
    """The instance ``spec`` describes."""
    return make_localizer(spec.model, spec.config, spec.device, spec.checkpoint)


def describe(model: str, loc: Localizer) -> ModelInfo:
    """What a run records of the plugin ``model`` built as ``loc``: its class, package, resolved config, device and
    checkpoint (with its sha256)."""
    cls = type(loc)
    package, package_version = package_of(cls)
    ck = loc.checkpoint_path
    return ModelInfo(spec=model, name=loc.name, kind=loc.kind, target=f"{cls.__module__}:{cls.__qualname__}",
                     package=package, package_version=package_version, config=loc.config, device=loc.device,
                     checkpoint=str(ck) if ck else None, checkpoint_sha256=sha256(ck) if ck else None,
                     checkpoint_trained_on=loc.checkpoint_fingerprint() if ck else None, code_sha256=code_sha256(cls))


def described_elsewhere(info: ModelInfo, model: str, checkpoint: Path | str | None, target: str, device: str
                        ) -> tuple[ModelInfo, PluginSpec]:
    """For a plugin built and described in another process (a sandboxed host, a Dask worker): what the run
    records (the model and checkpoint as typed, as a run that builds it here records them) and the spec every
    host builds it from (``target``, with the config as resolved there)."""
    spec = PluginSpec(target, dict(info.config), device, info.checkpoint)
    return replace(info, spec=model, checkpoint=info.checkpoint if checkpoint is None else str(checkpoint)), spec


def default_batch(kind: str, device: str) -> int:
    """Episodes per plugin call: 16 for a discriminative model; for a generative one, 1 on the CPU, because the
    refined search asks each episode for its own candidates and a call holds, per episode, as many as the
    batch's most demanding episode asks for (the others are padded, and the padding costs what a candidate
    does; docs/benchmark.md); on a GPU, :data:`GENERATIVE_BATCH_GPU` (larger calls; not measured there)."""
    if kind != "generative":
        return DISCRIMINATIVE_BATCH
    return GENERATIVE_BATCH_GPU if device.startswith("cuda") else 1


def default_workers(device: str) -> int:
    """x, y search processes: one per core this process may use (one thread each), or one on a GPU."""
    if device != "cpu":
        return 1
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
