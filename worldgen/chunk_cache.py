"""The chunks a renderer holds on the GPU: meshed when they first come within the view distance and in view,
dropped (with their GL buffers) when they fall far behind, so memory stays bounded over long walks and many
worlds; and the frustum culling that picks which to draw, nearest first."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import RenderConfig
from .mesher import merge_meshes, mesh_chunk
from .pose import Pose, camera_rotation
from .world import World


@dataclass
class ChunkRecord:
    """A chunk's GL buffer (None when the chunk has nothing to draw) and the height range of its geometry."""

    buffer: Any
    zlo: float
    zhi: float


class ChunkCache:
    """Per chunk key (cx, cy): its :class:`ChunkRecord`. ``gl`` makes the buffers (:mod:`worldgen.gldraw`);
    ``stats`` counts the chunks meshed."""

    def __init__(self, config: RenderConfig, gl: Any, stats: dict[str, int]):
        self.config, self._gl, self.stats = config, gl, stats
        self.records: dict[tuple[int, int], ChunkRecord] = {}

    def drop_all(self) -> None:
        """Delete every chunk's GL buffer (the GL context must be current)."""
        for rec in self.records.values():
            if rec.buffer is not None:
                rec.buffer.delete()
        self.records.clear()

    def _add(self, world: World, cx: int, cy: int) -> None:
        ch = world.chunk(cx, cy)
        n = world.chunk_size
        # Mesh needs each neighbour column's blocks only through the padding, which the chunk carries.
        meshes = mesh_chunk(ch.padded, ch.grass_tint, ch.foliage_tint, world.lighting)
        self.stats["chunks_meshed"] += 1
        parts = [meshes[k] for k in ("opaque", "plants", "water") if k in meshes]
        m = merge_meshes(parts)
        if m is None:
            self.records[(cx, cy)] = ChunkRecord(None, 0.0, 0.0)
            return
        ox, oy = cx * n, cy * n
        pos = m.positions + np.array([ox, oy, 0.0], np.float32)
        groups = []
        if "opaque" in meshes:  # face-plane extents in world coordinates
            off = (0.0, 0.0, ox, ox, oy, oy)
            groups = [(d, t, lo + off[d], hi + off[d]) for d, t, lo, hi in meshes["opaque"].groups]
        first = meshes["opaque"].n_triangles if "opaque" in meshes else 0
        np_ = meshes["plants"].n_triangles if "plants" in meshes else 0
        nw = meshes["water"].n_triangles if "water" in meshes else 0
        wz = meshes["water"].positions[:, 2] if nw else np.zeros(1)
        buf = self._gl.ChunkBuffer(pos, m.uvs, m.local, m.colors, m.indices, groups, (first, np_), (first + np_, nw),
                                   (float(wz.min()), float(wz.max())))
        zlo, zhi = float(pos[:, 2].min()), float(pos[:, 2].max())
        self.records[(cx, cy)] = ChunkRecord(buf, zlo, zhi)

    def update(self, world: World, pose: Pose) -> list[tuple[int, int]]:
        n = world.chunk_size
        vd = self.config.view_distance
        r = int(math.ceil(vd / n)) + 1
        ccx, ccy = math.floor(pose.x / n), math.floor(pose.y / n)
        keys = []
        for cx in range(ccx - r, ccx + r + 1):
            for cy in range(ccy - r, ccy + r + 1):
                dx = max(cx * n - pose.x, 0.0, pose.x - (cx + 1) * n)
                dy = max(cy * n - pose.y, 0.0, pose.y - (cy + 1) * n)
                if dx * dx + dy * dy <= vd * vd:
                    keys.append((cx, cy))
        new = [k for k in keys if k not in self.records]
        if new:  # mesh (and generate) a chunk only once it can be seen: many in range never are
            box = [(cx * n, (cx + 1) * n, cy * n, (cy + 1) * n, 0.0, float(world.config.height)) for cx, cy in new]
            for k, seen in zip(new, self._in_frustum(box, pose)[0], strict=True):
                if seen:
                    self._add(world, *k)
        # Drop chunks well outside the view distance so GL memory stays bounded on long walks.
        keep = r + 2
        for k in [k for k in self.records if max(abs(k[0] - ccx), abs(k[1] - ccy)) > keep]:
            buf = self.records.pop(k).buffer
            if buf is not None:
                buf.delete()
        return self._cull(keys, pose, n)

    def _in_frustum(self, boxes: list[tuple[float, ...]], pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """For boxes (x0, x1, y0, y1, z0, z1): whether each may meet the view frustum, and its nearest
        corner depth (conservative: a box is outside only if all corners lie beyond one side plane)."""
        b = np.asarray(boxes, dtype=np.float64)
        corners = np.stack([b[:, [i, j, k]] for i in (0, 1) for j in (2, 3) for k in (4, 5)], axis=1)
        cam = (corners - pose.position) @ camera_rotation(pose.yaw, pose.pitch)  # right, up, backward
        t = math.tan(math.radians(self.config.fov) / 2.0) * 1.05
        d = -cam[..., 2]
        outside = ((cam[..., 0] > t * d).all(1) | (-cam[..., 0] > t * d).all(1) | (cam[..., 1] > t * d).all(1)
                   | (-cam[..., 1] > t * d).all(1) | (d < 0).all(1))
        return ~outside, np.abs(d).min(1)

    def _cull(self, in_range: list[tuple[int, int]], pose: Pose, n: int) -> list[tuple[int, int]]:
        """The meshed chunks in range whose bounding box meets the view frustum, nearest first."""
        items = [k for k in in_range if k in self.records and self.records[k].buffer is not None]
        if not items:
            return []
        boxes = [(cx * n, (cx + 1) * n, cy * n, (cy + 1) * n, self.records[(cx, cy)].zlo, self.records[(cx, cy)].zhi)
                 for cx, cy in items]
        seen, near = self._in_frustum(boxes, pose)
        return [items[i] for i in sorted(np.nonzero(seen)[0], key=lambda i: near[i])]
