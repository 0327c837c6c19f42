"""Shared fixtures: one small real renderer per test session (real pyrender, off-screen)."""

from __future__ import annotations

import pytest

from worldgen import Renderer


@pytest.fixture(scope="session")
def renderer() -> Renderer:
    r = Renderer({"size": 64, "view_distance": 40})
    yield r
    r.close()
