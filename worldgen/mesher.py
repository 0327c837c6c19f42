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

WATER_SURFACE = B.WATER_SURFACE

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


_TILE_SIZE = _UV_TOP[B.ID["stone"], 2:] - _UV_TOP[B.ID["stone"], :2]  # (du, dv), the same for every tile


def tile_size() -> tuple[float, float]:
    """Atlas extent (du, dv) of one tile, inset included: a vertex's uv is its tile's origin, and the
    shader samples ``origin + fract(local) * tile_size``, so one quad may repeat a tile along a run."""
    return float(_TILE_SIZE[0]), float(_TILE_SIZE[1])


@dataclass
class MeshData:
    """Triangle mesh arrays (float32): positions (n, 3); uvs (n, 2), the atlas origin of each vertex's tile;
    local (n, 2), the vertex's coordinates on its face in tiles (0..1 for one block, 0..L along a merged run);
    colours (n, 4); indices (m, 3) uint32."""

    positions: np.ndarray
    uvs: np.ndarray
    local: np.ndarray
    colors: np.ndarray
    indices: np.ndarray
    # For opaque meshes: consecutive triangle groups by face direction, as (direction index into _DIRS,
    # triangles, lowest and highest face-plane coordinate along the direction's axis). A renderer may skip
    # a group whose faces all point away from the camera.
    groups: list[tuple[int, int, float, float]] = field(default_factory=list)

    @property
    def n_triangles(self) -> int:
        return int(self.indices.shape[0])


def _quads(corners: np.ndarray, uv_rect: np.ndarray, colors: np.ndarray, local: np.ndarray | None = None) -> MeshData:
    """Mesh of quads from corners (q, 4, 3), tile uv rects (q, 4), per-quad colours (q, 4) and optional
    per-corner face coordinates (q, 4, 2) (default: one tile per quad)."""
    q = corners.shape[0]
    if local is None:
        local = np.broadcast_to(_QUAD_UV[None], (q, 4, 2))
    base = (np.arange(q, dtype=np.uint32) * 4)[:, None]
    idx = np.concatenate([base + np.array([0, 1, 2], np.uint32), base + np.array([0, 2, 3], np.uint32)], axis=1)
    return MeshData(
        positions=corners.reshape(-1, 3).astype(np.float32),
        uvs=np.repeat(uv_rect[:, :2].astype(np.float32), 4, axis=0),
        local=np.asarray(local, dtype=np.float32).reshape(-1, 2),
        colors=np.repeat(colors.astype(np.float32), 4, axis=0),
        indices=idx.reshape(-1, 3),
    )


def _both_sides(m: MeshData) -> MeshData:
    """The mesh plus a copy with reversed winding, so it shows from both sides under back-face culling."""
    n = m.positions.shape[0]
    return MeshData(np.concatenate([m.positions, m.positions]), np.concatenate([m.uvs, m.uvs]),
                    np.concatenate([m.local, m.local]), np.concatenate([m.colors, m.colors]),
                    np.concatenate([m.indices, m.indices[:, ::-1] + np.uint32(n)]))


def merge_meshes(meshes: list[MeshData]) -> MeshData | None:
    """Concatenate meshes in order (their triangles draw in that order), or None if there are none."""
    if not meshes:
        return None
    offs = np.cumsum([0] + [m.positions.shape[0] for m in meshes[:-1]]).astype(np.uint32)
    return MeshData(np.concatenate([m.positions for m in meshes]), np.concatenate([m.uvs for m in meshes]),
                    np.concatenate([m.local for m in meshes]), np.concatenate([m.colors for m in meshes]),
                    np.concatenate([m.indices + o for m, o in zip(meshes, offs, strict=True)]))


# Run merging: per face direction, the axis along which adjacent equal faces are merged into one quad, and
# which face coordinate (0 = u, 1 = v) runs along it, and whether it runs the same way as the axis.
_RUN_AXIS = (0, 0, 1, 1, 0, 0)
MERGE_RUNS = True  # False meshes every face as its own quad (the tests compare both)


def _run_local(d: int) -> tuple[int, bool]:
    a = _RUN_AXIS[d]
    ca = _CORNERS[d][:, a]
    for q in (0, 1):
        if np.array_equal(_QUAD_UV[:, q], ca):
            return q, True
        if np.array_equal(_QUAD_UV[:, q], 1 - ca):
            return q, False
    raise AssertionError(f"direction {d}: no face coordinate runs along axis {a}")


_RUN_LOCAL = [_run_local(d) for d in range(6)]


def _merge_runs(d: int, i: np.ndarray, j: np.ndarray, k: np.ndarray, bid: np.ndarray, col: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Merge faces of direction ``d`` that are adjacent along its run axis and alike (same block, same
    8-bit colour) into runs. Returns (index of each run's first face, run lengths, quantized colours, order)."""
    ijk = (i, j, k)
    a = _RUN_AXIS[d]
    others = [ijk[x] for x in range(3) if x != a]
    qc = np.round(col * 255.0).astype(np.int32)
    order = np.lexsort((ijk[a], others[0], others[1], bid, qc[:, 0], qc[:, 1], qc[:, 2]))
    av = ijk[a][order]
    key = np.stack([others[0][order], others[1][order], bid[order], qc[order, 0], qc[order, 1], qc[order, 2]], 1)
    start = np.ones(av.size, dtype=bool)
    if av.size > 1 and MERGE_RUNS:
        start[1:] = ~((key[1:] == key[:-1]).all(1) & (av[1:] == av[:-1] + 1))
    first = np.nonzero(start)[0]
    length = np.diff(np.append(first, av.size))
    return order[first], length, qc[order[first]] / 255.0, order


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
            tinted = _TINT_TOP[bid] if d == 0 else _TINT_SIDE[bid]
            tint = np.where(_LEAF[bid][:, None], foliage_tint[i + 1, j + 1], grass_tint[i + 1, j + 1])
            col = np.clip(np.where(tinted[:, None], tint, 1.0) * shades[d][None, :], 0.0, 1.0)
            sel, length, col, _ = _merge_runs(d, i, j, k, bid, col)
            i, j, k, bid = i[sel], j[sel], k[sel], bid[sel]
            uv = _UV_TOP[bid] if d == 0 else (_UV_BOTTOM[bid] if d == 1 else _UV_SIDE[bid])
            a = _RUN_AXIS[d]
            corners = _CORNERS[d][None] + np.stack([i, j, k + z0], axis=1)[:, None, :].astype(np.float32)
            corners[:, :, a] += _CORNERS[d][None, :, a] * (length[:, None] - 1).astype(np.float32)
            q, same = _RUN_LOCAL[d]
            local = np.repeat(_QUAD_UV[None], i.size, axis=0)
            ca = _CORNERS[d][None, :, a] if same else 1 - _CORNERS[d][None, :, a]
            local[:, :, q] = ca * length[:, None]
            parts.append((corners, uv, np.concatenate([col, np.ones((i.size, 1))], axis=1), local))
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
    if parts:
        out["opaque"] = _quads(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                               np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]))
    if water_parts:
        out["water"] = _quads(np.concatenate([p[0] for p in water_parts]), np.concatenate([p[1] for p in water_parts]),
                              np.concatenate([p[2] for p in water_parts]))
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
