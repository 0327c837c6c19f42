"""Meshing culls hidden faces; the GL platform can be forced and is reported."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from worldgen import PRESETS
from worldgen import blocks as B
from worldgen.mesher import mesh_chunk


def _mesh(vox: np.ndarray) -> dict:
    tint = np.ones(vox.shape[:2] + (3,))
    return mesh_chunk(vox, tint, tint, PRESETS["noon"])


def _area(m) -> float:  # type: ignore[no-untyped-def]
    q = m.positions.reshape(-1, 4, 3).astype(np.float64)
    return float(np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 3] - q[:, 0]), axis=1).sum())


def test_only_faces_touching_air_or_water_are_meshed() -> None:
    vox = np.zeros((6, 6, 8), np.uint8)
    vox[1:5, 1:5, 0:3] = B.STONE  # a 4x4x3 block of stone inside the padding: 16 top + 48 side faces
    m = _mesh(vox)["opaque"]
    # Bottom faces at z=0 border the world floor (treated as stone) and are not meshed. Equal neighbours
    # merge into runs of 4 along one axis: 4 top quads and 3 per side.
    assert _area(m) == 16 + 4 * 4 * 3
    assert m.n_triangles == 2 * (4 + 4 * 3)
    assert m.local.max() == 4.0  # a run's face coordinates span its 4 tiles
    vox[1:5, 1:5, 3] = B.WATER  # water on top hides nothing: stone tops stay, water gets a surface
    m2 = _mesh(vox)
    assert m2["opaque"].n_triangles == m.n_triangles
    assert m2["water"].n_triangles == 2 * 2 * 16  # both windings
    vox[2, 2, 4] = B.ID["tall_grass"]
    assert _mesh(vox)["plants"].n_triangles == 2 * 2 * 2 * 1


def test_padding_neighbours_cull_border_faces() -> None:
    vox = np.zeros((4, 4, 4), np.uint8)
    vox[:, :, 0:2] = B.STONE  # solid everywhere including the padding: no side faces inside
    m = _mesh(vox)["opaque"]
    assert _area(m) == 4 and m.n_triangles == 2 * 2  # only the 2x2 interior tops, merged into 2 runs


def test_merged_runs_render_like_single_faces(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Merged quads repeat their tile in the shader: the picture is the one of one quad per face."""
    import worldgen.mesher as M
    from worldgen import Renderer, World
    from worldgen.demo import spawn_pose

    w = World(8, {"lighting": "noon"})
    imgs, tris = [], []
    for merge in (True, False):
        monkeypatch.setattr(M, "MERGE_RUNS", merge)
        with Renderer({"size": 96, "view_distance": 32}) as r:
            imgs.append(r.render(w, spawn_pose(w, yaw=40.0, pitch=-15.0)).astype(int))
            tris.append(r.stats["triangles_drawn"])
    same = np.all(imgs[0] == imgs[1], axis=-1).mean()
    assert tris[0] < 0.85 * tris[1]
    assert same > 0.97 and np.abs(imgs[0] - imgs[1]).mean() < 1.0


def _glcheck(platform: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYOPENGL_PLATFORM=platform)
    return subprocess.run([sys.executable, "-m", "worldgen.glcheck"], env=env, capture_output=True, text=True,
                          timeout=120)


def test_platform_can_be_forced_and_is_reported() -> None:
    res = _glcheck("osmesa")
    assert res.returncode == 0, res.stderr
    assert "platform=osmesa" in res.stdout and "OK" in res.stdout
    bad = _glcheck("glx-nope")
    assert bad.returncode != 0 and "PYOPENGL_PLATFORM" in bad.stderr
