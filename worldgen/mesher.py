"""Chunk meshing with face culling: only faces that touch a non-opaque neighbour are emitted.

Output per chunk is three vertex/index sets (opaque cubes, translucent water, cross-shaped plants) in
chunk-local coordinates, with texture coordinates into the atlas and the face shading and biome tint baked
into vertex colours, so the renderer needs no lights.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import blocks as B
from .lighting import Lighting
from .textures import TILE_INDEX, tile_uv

WATER_SURFACE = 0.875  # the water surface sits below the top of its block, as in Minecraft

# For each direction (+z, -z, +x, -x, +y, -y): neighbour offset and the 4 corners (counter-clockwise seen
# from outside) of the unit face, with texture (u, v) per corner.
_DIRS = [(0, 0, 1), (0, 0, -1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)]
_CORNERS = np.array([
    [[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
    [[0, 0, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0]],
    [[1, 0, 0], [1, 1, 0], [1, 1, 1], [1, 0, 1]],
    [[0, 1, 0], [0, 0, 0], [0, 0, 1], [0, 1, 1]],
    [[1, 1, 0], [0, 1, 0], [0, 1, 1], [1, 1, 1]],
    [[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]],
], dtype=np.float32)
_QUAD_UV = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float32)


def _tile_table(attr: str) -> np.ndarray:
    rows = []
    for b in B.BLOCKS:
        name = getattr(b, attr)
        rows.append(tile_uv(TILE_INDEX[name]) if name else (0.0, 0.0, 0.0, 0.0))
    return np.array(rows, dtype=np.float32)


_UV_TOP, _UV_SIDE, _UV_BOTTOM = _tile_table("top"), _tile_table("side"), _tile_table("bottom")
_TINT_TOP = np.array([b.tint_top for b in B.BLOCKS])
_TINT_SIDE = np.array([b.tint_side for b in B.BLOCKS])
_CUBE = np.array([b.kind == "cube" for b in B.BLOCKS])
_LEAF = np.array(["leaves" in b.name for b in B.BLOCKS])


@dataclass
class MeshData:
    """Triangle mesh arrays: positions (n, 3), uvs (n, 2), colours (n, 4) float32, indices (m, 3)."""

    positions: np.ndarray
    uvs: np.ndarray
    colors: np.ndarray
    indices: np.ndarray
    # For opaque meshes: consecutive triangle groups by face direction, as (direction index into _DIRS,
    # triangles, lowest and highest face-plane coordinate along the direction's axis). A renderer may skip
    # a group whose faces all point away from the camera.
    groups: list[tuple[int, int, float, float]] = field(default_factory=list)

    @property
    def n_triangles(self) -> int:
        return int(self.indices.shape[0])


def _quads(corners: np.ndarray, uv_rect: np.ndarray, colors: np.ndarray) -> MeshData:
    """Mesh of quads from corners (q, 4, 3), uv rects (q, 4) and per-quad colours (q, 4)."""
    q = corners.shape[0]
    u = uv_rect[:, None, 0] + _QUAD_UV[None, :, 0] * (uv_rect[:, None, 2] - uv_rect[:, None, 0])
    v = uv_rect[:, None, 1] + _QUAD_UV[None, :, 1] * (uv_rect[:, None, 3] - uv_rect[:, None, 1])
    base = (np.arange(q, dtype=np.uint32) * 4)[:, None]
    idx = np.concatenate([base + np.array([0, 1, 2], np.uint32), base + np.array([0, 2, 3], np.uint32)], axis=1)
    return MeshData(
        positions=corners.reshape(-1, 3).astype(np.float32),
        uvs=np.stack([u, v], axis=-1).reshape(-1, 2).astype(np.float32),
        colors=np.repeat(colors.astype(np.float32), 4, axis=0),
        indices=idx.reshape(-1, 3),
    )


def _both_sides(m: MeshData) -> MeshData:
    """The mesh plus a copy with reversed winding, so it shows from both sides under back-face culling."""
    n = m.positions.shape[0]
    return MeshData(np.concatenate([m.positions, m.positions]), np.concatenate([m.uvs, m.uvs]),
                    np.concatenate([m.colors, m.colors]),
                    np.concatenate([m.indices, m.indices[:, ::-1] + np.uint32(n)]))


def merge_meshes(meshes: list[MeshData]) -> MeshData | None:
    """Concatenate meshes in order (their triangles draw in that order), or None if there are none."""
    if not meshes:
        return None
    offs = np.cumsum([0] + [m.positions.shape[0] for m in meshes[:-1]]).astype(np.uint32)
    return MeshData(np.concatenate([m.positions for m in meshes]), np.concatenate([m.uvs for m in meshes]),
                    np.concatenate([m.colors for m in meshes]),
                    np.concatenate([m.indices + o for m, o in zip(meshes, offs, strict=True)]))


def mesh_chunk(vox: np.ndarray, grass_tint: np.ndarray, foliage_tint: np.ndarray, light: Lighting,
               water_alpha: float = 0.72) -> dict[str, MeshData]:
    """Mesh the interior of a padded chunk.

    ``vox`` is (n+2, n+2, height) with one block of padding on each horizontal side taken from the
    neighbours; tints are (n+2, n+2, 3). Coordinates are local: interior block (i, j, k) spans
    [i, i+1) x [j, j+1) x [k, k+1). Returns meshes keyed "opaque", "water", "plants" (absent when empty).
    """
    nonair = np.nonzero((vox[1:-1, 1:-1] != B.AIR).any(axis=(0, 1)))[0]
    if nonair.size == 0:
        return {}
    z0, z1 = int(nonair[0]), int(nonair[-1]) + 1
    lo = max(z0 - 1, 0)
    hi = min(z1 + 1, vox.shape[2])
    # Pad vertically with air so every direction has a neighbour slice; only [z0, z1) is meshed.
    sub = np.zeros((vox.shape[0], vox.shape[1], hi - lo + 2), dtype=np.uint8)
    sub[:, :, 1 : 1 + hi - lo] = vox[:, :, lo:hi]
    if lo == 0:
        sub[:, :, 0] = B.STONE
    zs = slice(1 + z0 - lo, 1 + z1 - lo)
    core = sub[1:-1, 1:-1, zs]
    opaque_n = B.OPAQUE[sub]
    cube = _CUBE[core]
    water = B.LIQUID[core]
    shades = light.face_shades()
    out: dict[str, MeshData] = {}

    parts = []
    water_parts = []
    groups: list[tuple[int, int, float, float]] = []
    for d, (dx, dy, dz) in enumerate(_DIRS):
        nb_sl = (slice(1 + dx, sub.shape[0] - 1 + dx), slice(1 + dy, sub.shape[1] - 1 + dy),
                 slice(zs.start + dz, zs.stop + dz))
        nb_opaque = opaque_n[nb_sl]
        face = cube & ~nb_opaque
        i, j, k = np.nonzero(face)
        if i.size:
            bid = core[i, j, k]
            uv = _UV_TOP[bid] if d == 0 else (_UV_BOTTOM[bid] if d == 1 else _UV_SIDE[bid])
            tinted = _TINT_TOP[bid] if d == 0 else _TINT_SIDE[bid]
            tint = np.where(_LEAF[bid][:, None], foliage_tint[i + 1, j + 1], grass_tint[i + 1, j + 1])
            col = np.where(tinted[:, None], tint, 1.0) * shades[d][None, :]
            corners = _CORNERS[d][None] + np.stack([i, j, k + z0], axis=1)[:, None, :].astype(np.float32)
            parts.append((corners, uv, np.concatenate([col, np.ones((i.size, 1))], axis=1)))
            axis = 2 if d < 2 else (0 if d < 4 else 1)
            plane = corners[:, 0, axis]
            groups.append((d, 2 * int(i.size), float(plane.min()), float(plane.max())))
        if d == 0:
            nb = sub[nb_sl]
            wface = water & ~B.LIQUID[nb] & ~nb_opaque
            i, j, k = np.nonzero(wface)
            if i.size:
                corners = _CORNERS[0][None] + np.stack([i, j, k + z0], axis=1)[:, None, :].astype(np.float32)
                corners[:, :, 2] -= 1.0 - WATER_SURFACE
                uv = np.repeat(_UV_TOP[B.WATER][None], i.size, axis=0)
                col = np.concatenate([np.repeat(shades[0][None], i.size, 0), np.full((i.size, 1), water_alpha)], 1)
                water_parts.append((corners, uv, col))
    for key, ps in (("opaque", parts), ("water", water_parts)):
        if ps:
            out[key] = _quads(np.concatenate([p[0] for p in ps]), np.concatenate([p[1] for p in ps]),
                              np.concatenate([p[2] for p in ps]))
    if "opaque" in out:
        out["opaque"].groups = groups
    if "water" in out:  # seen from below by a swimming camera too
        out["water"] = _both_sides(out["water"])

    i, j, k = np.nonzero(B.CROSS[core])
    if i.size:
        bid = core[i, j, k]
        base = np.stack([i, j, k + z0], axis=1).astype(np.float32)
        a, b = 0.15, 0.85
        diag = np.array([[[a, a, 0], [b, b, 0], [b, b, 1], [a, a, 1]], [[a, b, 0], [b, a, 0], [b, a, 1], [a, b, 1]]],
                        dtype=np.float32)
        corners = (base[:, None, None, :] + diag[None]).reshape(-1, 4, 3)
        uv = np.repeat(_UV_SIDE[bid], 2, axis=0)
        tint = np.where(_TINT_SIDE[bid][:, None], grass_tint[i + 1, j + 1], 1.0) * light.cross_shade()[None, :]
        col = np.repeat(np.concatenate([tint, np.ones((i.size, 1))], axis=1), 2, axis=0)
        out["plants"] = _both_sides(_quads(corners, uv, col))
    return out
