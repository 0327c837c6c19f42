"""Off-screen rendering of worlds (pyrender's EGL or OSMesa context), one renderer reused across worlds.

This module owns the GL context's lifecycle and the draw passes. Chunks stream in and out through
:mod:`worldgen.chunk_cache` (meshed when first in view, dropped when far behind, so memory stays bounded over
long walks and many worlds). Shading is baked into vertex colours (no lights); drawing is done by
:mod:`worldgen.gldraw`. The sky gradient, the square sun, Minecraft-style flat clouds,
distance fog and the underwater look are composited from the depth buffer in numpy (:mod:`worldgen.compositing`).
"""

from __future__ import annotations

import importlib
import logging
import math
import os
import sys
import warnings
from typing import Any

import numpy as np

from .chunk_cache import ChunkCache
from .compositing import Compositor
from .config import RenderConfig, from_dict
from .glplatform import select_platform
from .mesher import tile_size
from .pose import Pose
from .textures import atlas
from .world import World

log = logging.getLogger(__name__)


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
            with warnings.catch_warnings():  # PyOpenGL 4 warns that the setting comes too late; 3.1 honours it
                warnings.simplefilter("ignore")
                OpenGL.ERROR_CHECKING = os.environ.get("MCLOC_GL_DEBUG", "") == "1"
        import pyrender  # imported after the platform is chosen; provides the off-screen context

        from . import gldraw  # imports OpenGL, which reads PYOPENGL_PLATFORM once: only after the choice above

        c = self.config
        self._r = pyrender.OffscreenRenderer(c.size, c.size)
        self._r._platform.make_current()
        from OpenGL import GL

        self.gl_info = {"platform": self.platform, **{k: GL.glGetString(v).decode(errors="replace") for k, v in (
            ("vendor", GL.GL_VENDOR), ("renderer", GL.GL_RENDERER), ("version", GL.GL_VERSION))}}
        self._program = gldraw.BlockProgram()
        self._fb = gldraw.Framebuffer(c.size, c.msaa)
        self._tex = gldraw.upload_atlas(np.asarray(atlas()))
        self._near, self._far = c.near, c.view_distance * 2.0
        self._proj = perspective(c.fov, self._near, self._far)
        _LIVE.add(id(self))
        self._compositor = Compositor(c)
        self._world: World | None = None
        self.stats = {"chunks_meshed": 0, "triangles_drawn": 0}
        self._chunks = ChunkCache(c, gldraw, self.stats)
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
            self._chunks.drop_all()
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

    def set_world(self, world: World) -> None:
        """Switch to another world, dropping the previous world's meshes."""
        if world is not self._world:
            self._chunks.drop_all()
            self._world = world

    # -- rendering -----------------------------------------------------------------------------
    def render(self, world: World, pose: Any, depth: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """RGB image (size, size, 3) uint8 of ``world`` from ``pose``; with ``depth`` also the per-pixel
        distance along the view axis in blocks (float32, 0 where only sky is seen)."""
        if self._r is None:
            raise RuntimeError("renderer is closed")
        p = _as_pose(pose)
        self.set_world(world)
        self._r._platform.make_current()
        visible = self._chunks.update(world, p)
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
        bufs = [self._chunks.records[k].buffer for k in visible]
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
