"""Shared fixtures: one small real renderer per test session (real pyrender, off-screen), the benchmark's
frame cache kept in a temporary folder, and :func:`tiny_dataset_at` for the packages' own tiny datasets."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from walker.config import GenConfig
from walker.generate import generate
from walker.presets import preset
from worldgen import Renderer


@pytest.fixture(scope="session")
def renderer() -> Renderer:
    r = Renderer({"size": 64, "view_distance": 40})
    yield r
    r.close()


@pytest.fixture(scope="session", autouse=True)
def _cache_in_tmp(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep the benchmark's frame cache out of the user's home during tests (subprocesses inherit it)."""
    os.environ["MCLOC_CACHE"] = str(tmp_path_factory.mktemp("cache"))


def tiny_config(**over: object) -> GenConfig:
    """The ``tiny`` preset with ``over`` merged over it."""
    return GenConfig.from_dict(preset("tiny", **over))


def tiny_dataset_at(tmp_path_factory: pytest.TempPathFactory, name: str, **over: object) -> Path:
    """A real dataset of the ``tiny`` preset (with ``over``), generated into a fresh temporary folder."""
    out = tmp_path_factory.mktemp(name) / "data"
    generate(tiny_config(**over), out, workers=1)
    return out


def sigint_at_default() -> None:
    """A ``preexec_fn`` for a CLI the tests interrupt with a real SIGINT: a job started in the background by a
    shell inherits SIGINT ignored, and Python then never raises KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
