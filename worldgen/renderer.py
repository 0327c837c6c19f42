"""Off-screen rendering of worlds (pyrender's EGL or OSMesa context), one renderer reused across worlds.

Chunks are meshed when they first come within the view distance and dropped (with their GL buffers) when
they fall far behind, so memory stays bounded over long walks and many worlds. Shading is baked into vertex
colours (no lights); drawing is done by :mod:`worldgen.gldraw`. The sky gradient, the square sun, Minecraft-style flat clouds,
distance fog and the underwater look are composited from the depth buffer in numpy (:mod:`worldgen.compositing`).
"""

from __future__ import annotations

import importlib
import logging
import math
import os
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from .compositing import Compositor
from .config import RenderConfig, from_dict
from .glplatform import select_platform
from .mesher import merge_meshes, mesh_chunk, tile_size
from .pose import Pose, camera_rotation
from .textures import atlas
from .world import World

log = logging.getLogger(__name__)


@dataclass
class ChunkRecord:
    """A chunk's GL buffer (None when the chunk has nothing to draw) and the height range of its geometry."""

    buffer: Any
    zlo: float
    zhi: float


_LIVE: set[int] = set()  # ids of open renderers in this process


def _as_pose(pose: Any) -> Pose:
    if isinstance(pose, Pose):
        return pose
    return Pose.from_array(pose)


def perspective(fov_deg: float, near: float, far: float) -> np.ndarray:
    """OpenGL projection matrix of a square image with vertical field of view ``fov_deg``."""
    f = 1.0 / math.tan(math.radians(fov_deg) / 2.0)
    return np.array([[f, 0, 0, 0], [0, f, 0, 0], [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
                     [0, 0, -1, 0]], dtype=np.float64)


class Renderer:
    """Renders RGB frames (uint8, size x size x 3) of a :class:`World` for 5-DoF poses.

    Use one instance for all frames of a world and for successive worlds; call :meth:`close` (or use it as
    a context manager) to release the GL context.
    """

    def __init__(self, config: RenderConfig | dict[str, Any] | None = None):
        self.config = config if isinstance(config, RenderConfig) else from_dict(RenderConfig, config)
        self.platform = select_platform()
        import OpenGL

        if "OpenGL.GL" not in sys.modules:
            # PyOpenGL checks glGetError after every GL call, which costs more than a draw here; the
            # platform module (EGL/OSMesa) needs its checker, so it is imported first. MCLOC_GL_DEBUG=1
            # keeps the checks.
            importlib.import_module("OpenGL.EGL" if self.platform == "egl" else "OpenGL.osmesa")
            OpenGL.ERROR_CHECKING = os.environ.get("MCLOC_GL_DEBUG", "") == "1"
        import pyrender  # imported after the platform is chosen; provides the off-screen context

        from . import gldraw

        self._gl = gldraw
        c = self.config
        self._r = pyrender.OffscreenRenderer(c.size, c.size)
        self._r._platform.make_current()
        self._program = gldraw.BlockProgram()
        self._fb = gldraw.Framebuffer(c.size, c.msaa)
        self._tex = gldraw.upload_atlas(np.asarray(atlas()))
        self._near, self._far = c.near, c.view_distance * 2.0
        self._proj = perspective(c.fov, self._near, self._far)
        _LIVE.add(id(self))
        self._compositor = Compositor(c)
        self._world: World | None = None
        self._nodes: dict[tuple[int, int], ChunkRecord] = {}
        self.stats = {"chunks_meshed": 0, "triangles_drawn": 0}
        log.info("renderer %dx%d on %s", c.size, c.size, self.platform)

    # -- lifecycle -----------------------------------------------------------------------------
    def close(self) -> None:
        """Release the GL context and all GL objects."""
        if getattr(self, "_r", None) is not None:
            from OpenGL import GL

            _LIVE.discard(id(self))
            r, self._r = self._r, None
            plat = r._platform
            plat.make_current()
            self._drop_all()
            self._program.delete()
            self._fb.delete()
            GL.glDeleteTextures(1, [self._tex])
            r._renderer.delete()
            if self.platform == "egl" and _LIVE:
                # pyrender would eglTerminate the display, which all renderers of the process share,
                # killing the others' contexts: destroy only this context while others are alive.
                from OpenGL import EGL

                EGL.eglMakeCurrent(plat._egl_display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
                EGL.eglDestroyContext(plat._egl_display, plat._egl_context)
                plat._egl_context = None
                plat._egl_display = None
            else:
                plat.delete_context()
            r._renderer = None
            r._platform = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown may have torn GL down already
            pass

    def _drop_all(self) -> None:
        for rec in self._nodes.values():
            if rec.buffer is not None:
                rec.buffer.delete()
        self._nodes.clear()

    def set_world(self, world: World) -> None:
        """Switch to another world, dropping the previous world's meshes."""
        if world is not self._world:
            self._drop_all()
            self._world = world

    # -- chunk streaming -----------------------------------------------------------------------
    def _add_chunk(self, world: World, cx: int, cy: int) -> None:
        ch = world.chunk(cx, cy)
        n = world.chunk_size
        # Mesh needs each neighbour column's blocks only through the padding, which the chunk carries.
        meshes = mesh_chunk(ch.padded, ch.grass_tint, ch.foliage_tint, world.lighting)
        self.stats["chunks_meshed"] += 1
        parts = [meshes[k] for k in ("opaque", "plants", "water") if k in meshes]
        m = merge_meshes(parts)
        if m is None:
            self._nodes[(cx, cy)] = ChunkRecord(None, 0.0, 0.0)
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
        self._nodes[(cx, cy)] = ChunkRecord(buf, zlo, zhi)

    def _update_chunks(self, world: World, pose: Pose) -> list[tuple[int, int]]:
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
        new = [k for k in keys if k not in self._nodes]
        if new:  # mesh (and generate) a chunk only once it can be seen: many in range never are
            box = [(cx * n, (cx + 1) * n, cy * n, (cy + 1) * n, 0.0, float(world.config.height)) for cx, cy in new]
            for k, seen in zip(new, self._in_frustum(box, pose)[0], strict=True):
                if seen:
                    self._add_chunk(world, *k)
        # Drop chunks well outside the view distance so GL memory stays bounded on long walks.
        keep = r + 2
        for k in [k for k in self._nodes if max(abs(k[0] - ccx), abs(k[1] - ccy)) > keep]:
            buf = self._nodes.pop(k).buffer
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
        items = [k for k in in_range if k in self._nodes and self._nodes[k].buffer is not None]
        if not items:
            return []
        boxes = [(cx * n, (cx + 1) * n, cy * n, (cy + 1) * n, self._nodes[(cx, cy)].zlo, self._nodes[(cx, cy)].zhi)
                 for cx, cy in items]
        seen, near = self._in_frustum(boxes, pose)
        return [items[i] for i in sorted(np.nonzero(seen)[0], key=lambda i: near[i])]

    # -- rendering -----------------------------------------------------------------------------
    def render(self, world: World, pose: Any, depth: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """RGB image (size, size, 3) uint8 of ``world`` from ``pose``; with ``depth`` also the per-pixel
        distance along the view axis in blocks (float32, 0 where only sky is seen)."""
        if self._r is None:
            raise RuntimeError("renderer is closed")
        p = _as_pose(pose)
        self.set_world(world)
        self._r._platform.make_current()
        visible = self._update_chunks(world, p)
        color, zbuf = self._draw(world, p, visible)
        img = self._compositor.composite(world, p, color, zbuf)
        return (img, zbuf) if depth else img

    def _draw(self, world: World, p: Pose, visible: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
        from OpenGL import GL

        s = self.config.size
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self._fb.draw)
        GL.glViewport(0, 0, s, s)
        GL.glClearColor(*world.lighting.horizon, 1.0)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_CULL_FACE)
        GL.glCullFace(GL.GL_BACK)
        GL.glFrontFace(GL.GL_CCW)
        GL.glUseProgram(self._program.id)
        vp = self._proj @ np.linalg.inv(p.camera_to_world())
        GL.glUniformMatrix4fv(self._program.view_proj, 1, GL.GL_TRUE, vp.astype(np.float32))
        GL.glActiveTexture(GL.GL_TEXTURE0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, self._tex)
        GL.glUniform1i(self._program.atlas, 0)
        GL.glUniform2f(self._program.tile_size, *tile_size())
        GL.glDisable(GL.GL_BLEND)
        cam = (p.z, p.z, p.x, p.x, p.y, p.y)
        tris = 0
        bufs = [self._nodes[k].buffer for k in visible]
        # Opaque faces front to back (early depth rejection), skipping direction groups that face away.
        for buf in bufs:
            ranges, first = [], 0
            for d, t, lo, hi in buf.groups:
                if (cam[d] > lo) if d % 2 == 0 else (cam[d] < hi):
                    ranges.append((first, t))
                first += t
            if buf.plants[1]:  # cut-outs: alpha-tested, no blending needed
                ranges.append(buf.plants)
            tris += buf.draw_ranges(ranges)
        # Water last, back to front, blended over everything else.
        GL.glEnable(GL.GL_BLEND)
        GL.glBlendFunc(GL.GL_SRC_ALPHA, GL.GL_ONE_MINUS_SRC_ALPHA)
        for buf in reversed(bufs):
            first, n = buf.water
            if n:
                # The mesher emits the surface facing up, then the same quads facing down (_both_sides):
                # draw only the half that can face the camera.
                half, (zlo, zhi) = n // 2, buf.water_z
                ranges = ([(first, half)] if p.z > zlo else []) + ([(first + half, half)] if p.z < zhi else [])
                tris += buf.draw_ranges(ranges)
        GL.glBindVertexArray(0)
        self.stats["triangles_drawn"] = tris
        color, win = self._fb.read_pixels()
        # Window depth to distance along the view axis (0 where nothing was drawn), as pyrender reports it.
        n, f = self._near, self._far
        zbuf = np.zeros(win.shape, np.float32)
        hit = win < 1.0
        zn = 2.0 * win[hit] - 1.0
        zbuf[hit] = (2.0 * n * f) / (f + n - zn * (f - n))
        return color, zbuf
