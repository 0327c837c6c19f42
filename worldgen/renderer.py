"""Off-screen rendering of worlds with pyrender (EGL or OSMesa), one renderer reused across worlds.

Chunks are meshed when they first come within the view distance and dropped (with their GL buffers) when
they fall far behind, so memory stays bounded over long walks and many worlds. Shading is baked into vertex
colours (pyrender's FLAT mode, no lights); the sky gradient, the square sun, Minecraft-style flat clouds,
distance fog and the underwater look are composited from the depth buffer in numpy.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from .config import RenderConfig, from_dict
from .glplatform import select_platform
from .mesher import merge_meshes, mesh_chunk
from .pose import Pose, camera_rotation, pixel_rays
from .textures import atlas
from .world import World

log = logging.getLogger(__name__)

SHADER_DIR = Path(__file__).with_name("shaders")

UNDERWATER_FOG = np.array([0.09, 0.20, 0.45])
UNDERWATER_TINT = np.array([0.55, 0.70, 1.0])
SUN_COLOR = np.array([1.0, 0.98, 0.82])
CLOUD_VIEW = 420.0  # horizontal distance (blocks) over which clouds fade into the horizon


_MSAA = {"samples": 0}
_LIVE: set[int] = set()  # ids of open renderers in this process


def _set_msaa_samples(samples: int) -> None:
    """Make pyrender's off-screen framebuffer use ``samples`` MSAA samples instead of its fixed 4.

    On llvmpipe 4x MSAA costs about 40% of a 128x128 frame; pyrender offers no option, so the one GL
    call it uses to allocate the multisample buffers is wrapped. Applies to framebuffers made afterwards.
    """
    import pyrender.renderer as prr
    from OpenGL import GL

    _MSAA["samples"] = int(samples)
    if not getattr(prr, "_mcloc_msaa_patched", False):
        def storage(target: int, _samples: int, fmt: int, w: int, h: int) -> None:
            GL.glRenderbufferStorageMultisample(target, _MSAA["samples"], fmt, w, h)

        prr.glRenderbufferStorageMultisample = storage
        prr._mcloc_msaa_patched = True


def _as_pose(pose: Any) -> Pose:
    if isinstance(pose, Pose):
        return pose
    return Pose.from_array(pose)


class Renderer:
    """Renders RGB frames (uint8, size x size x 3) of a :class:`World` for 5-DoF poses.

    Use one instance for all frames of a world and for successive worlds; call :meth:`close` (or use it as
    a context manager) to release the GL context.
    """

    def __init__(self, config: RenderConfig | dict[str, Any] | None = None):
        self.config = config if isinstance(config, RenderConfig) else from_dict(RenderConfig, config)
        self.platform = select_platform()
        import pyrender  # imported after the platform is chosen

        self._pr = pyrender
        c = self.config
        self._r = pyrender.OffscreenRenderer(c.size, c.size)
        # Our own FLAT shaders (alpha-tested cut-outs); pyrender's interface, in worldgen/shaders.
        from pyrender.shader_program import ShaderProgramCache

        self._r._renderer._program_cache = ShaderProgramCache(shader_dir=str(SHADER_DIR))
        self._scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 1.0], ambient_light=[1.0, 1.0, 1.0])
        self._cam = pyrender.PerspectiveCamera(yfov=math.radians(c.fov), znear=c.near, zfar=c.view_distance * 2.0,
                                               aspectRatio=1.0)
        self._cam_node = self._scene.add(self._cam, pose=np.eye(4))
        tex = pyrender.Texture(source=np.asarray(atlas()), source_channels="RGBA",
                               sampler=pyrender.Sampler(magFilter=9728, minFilter=9986))  # NEAREST, NEAREST_MIPMAP_LINEAR
        # One blended, single-sided material for all chunk geometry: opaque texels (alpha 1) blend to
        # themselves, and each chunk is a single draw call (pyrender's per-draw Python cost dominates).
        # Water and plants are emitted with both windings by the mesher instead of being double-sided.
        self._material = pyrender.MetallicRoughnessMaterial(baseColorTexture=tex,
                                                            baseColorFactor=[1.0, 1.0, 1.0, 1.0], alphaMode="BLEND")
        _set_msaa_samples(c.msaa)
        self._limit_mip_levels(tex)
        _LIVE.add(id(self))
        self._rays = pixel_rays(c.size, c.fov)
        self._ray_len = np.linalg.norm(self._rays, axis=-1)
        self._world: World | None = None
        self._nodes: dict[tuple[int, int], tuple[Any, float, float]] = {}
        self.stats = {"chunks_meshed": 0, "triangles_drawn": 0}
        log.info("renderer %dx%d on %s", c.size, c.size, self.platform)

    def _limit_mip_levels(self, tex: Any, max_level: int = 4) -> None:
        """Stop mipmapping at 1 texel per tile so atlas tiles (and cut-out alpha) never mix.

        pyrender builds the full mip chain when it uploads the texture; the texture exists on the GPU
        only after a render that uses it, so one tiny mesh is rendered once here.
        """
        from OpenGL import GL

        pr = self._pr
        tri = pr.Primitive(positions=np.zeros((3, 3), np.float32), texcoord_0=np.zeros((3, 2), np.float32),
                           indices=np.array([[0, 1, 2]], np.uint32), material=self._material)
        node = self._scene.add(pr.Mesh([tri]))
        self._r.render(self._scene, flags=pr.RenderFlags.FLAT)
        GL.glBindTexture(GL.GL_TEXTURE_2D, tex._texid)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAX_LEVEL, max_level)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        self._scene.remove_node(node)
        self._tex = tex

    # -- lifecycle -----------------------------------------------------------------------------
    def close(self) -> None:
        """Release the GL context and all GL objects."""
        if getattr(self, "_r", None) is not None:
            self._drop_all()
            _LIVE.discard(id(self))
            r, self._r = self._r, None
            plat = r._platform
            plat.make_current()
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
        for node, _, _ in self._nodes.values():
            self._scene.remove_node(node)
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
        # Draw order inside the chunk matters for blending: opaque first, then water, then plants.
        m = merge_meshes([meshes[k] for k in ("opaque", "water", "plants") if k in meshes])
        if m is None:
            self._nodes[(cx, cy)] = (None, 0.0, 0.0)
            return
        prims = [self._pr.Primitive(positions=m.positions, texcoord_0=m.uvs, color_0=m.colors, indices=m.indices,
                                    material=self._material)]
        zlo, zhi = float(m.positions[:, 2].min()), float(m.positions[:, 2].max())
        pose = np.eye(4)
        pose[:2, 3] = (cx * n, cy * n)
        node = self._scene.add(self._pr.Mesh(prims), pose=pose)
        self._nodes[(cx, cy)] = (node, zlo, zhi)

    def _update_chunks(self, world: World, pose: Pose) -> None:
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
        for k in keys:
            if k not in self._nodes:
                self._add_chunk(world, *k)
        # Drop chunks well outside the view distance so GL memory stays bounded on long walks.
        keep = r + 2
        for k in [k for k in self._nodes if max(abs(k[0] - ccx), abs(k[1] - ccy)) > keep]:
            node = self._nodes.pop(k)[0]
            if node is not None:
                self._scene.remove_node(node)
        self._cull(set(keys), pose, n)

    def _cull(self, in_range: set[tuple[int, int]], pose: Pose, n: int) -> None:
        items = [(k, v) for k, v in self._nodes.items() if v[0] is not None]
        if not items:
            return
        rot = camera_rotation(pose.yaw, pose.pitch)
        t = math.tan(math.radians(self.config.fov) / 2.0) * 1.05
        corners = []
        for (cx, cy), (_, zlo, zhi) in items:
            xs, ys, zs = (cx * n, (cx + 1) * n), (cy * n, (cy + 1) * n), (zlo, zhi)
            corners.append([(x, y, z) for x in xs for y in ys for z in zs])
        cam = (np.asarray(corners) - pose.position) @ rot  # (k, 8, 3): right, up, backward
        d = -cam[..., 2]
        outside = ((cam[..., 0] > t * d).all(1) | (-cam[..., 0] > t * d).all(1) | (cam[..., 1] > t * d).all(1)
                   | (-cam[..., 1] > t * d).all(1) | (d < 0).all(1))
        tris = 0
        for ((k, (node, _, _)), out) in zip(items, outside, strict=True):
            vis = (k in in_range) and not out
            node.mesh.is_visible = vis
            if vis:
                tris += sum(int(p.indices.shape[0]) for p in node.mesh.primitives)
        self.stats["triangles_drawn"] = tris

    # -- rendering -----------------------------------------------------------------------------
    def render(self, world: World, pose: Any, depth: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """RGB image (size, size, 3) uint8 of ``world`` from ``pose``; with ``depth`` also the per-pixel
        distance along the view axis in blocks (float32, 0 where only sky is seen)."""
        if self._r is None:
            raise RuntimeError("renderer is closed")
        p = _as_pose(pose)
        self.set_world(world)
        self._update_chunks(world, p)
        self._scene.set_pose(self._cam_node, p.camera_to_world())
        self._scene.bg_color = [*world.lighting.horizon, 1.0]
        color, zbuf = self._r.render(self._scene, flags=self._pr.RenderFlags.FLAT)
        img = self._composite(world, p, color, zbuf)
        return (img, zbuf.astype(np.float32)) if depth else img

    def _sky(self, world: World, pose: Pose, dirs: np.ndarray, open_sky: np.ndarray) -> np.ndarray:
        """Sky colour (n, 3) along unit rays ``dirs`` (n, 3): gradient, square sun, and clouds on the rays
        flagged ``open_sky`` (nothing drawn in front: terrain is always below the cloud plane)."""
        light = world.lighting
        k = np.clip(dirs[:, 2] * (1.0 / 0.55), 0.0, 1.0) ** 0.8
        hor = np.asarray(light.horizon, dtype=np.float32)
        sky = hor + (np.asarray(light.zenith, dtype=np.float32) - hor) * k[:, None]
        if light.show_sun:
            s = light.sun_direction
            a1 = np.cross(s, [0.0, 0.0, 1.0])
            a1 /= np.linalg.norm(a1)
            a2 = np.cross(a1, s)
            sun = (dirs @ s > 0) & (np.abs(dirs @ a1) < 0.055) & (np.abs(dirs @ a2) < 0.055)
            sky[sun] = SUN_COLOR
        up = np.nonzero(open_sky & (dirs[:, 2] > 0.02))[0]
        if up.size:
            d = dirs[up]
            tz = (world.config.cloud_height - pose.z) / d[:, 2]
            hd = tz * np.sqrt(np.maximum(0.0, 1.0 - d[:, 2] ** 2))
            cloudy = world.clouds_at(pose.x + tz * d[:, 0], pose.y + tz * d[:, 1])
            a = np.where(cloudy, 0.85 * (1.0 - np.clip(hd * (1.0 / CLOUD_VIEW), 0.0, 1.0) ** 2), 0.0)[:, None]
            sky[up] = sky[up] * (1 - a) + np.asarray(light.cloud_color) * a
        return sky

    def _composite(self, world: World, pose: Pose, color: np.ndarray, zbuf: np.ndarray) -> np.ndarray:
        """Blend fog and sky into the rendered colour, on the pixels that need it only."""
        c = self.config
        geom = zbuf > 0
        dist = zbuf * self._ray_len
        underwater = world.is_water(pose.x, pose.y, pose.z)
        if underwater:
            f = np.where(geom, np.clip(dist * (1.0 / c.underwater_view), 0.0, 1.0), 1.0)
        else:
            fs, fe = c.fog_start * c.view_distance, c.view_distance
            f = np.where(geom, np.clip((dist - fs) * (1.0 / (fe - fs)), 0.0, 1.0), 1.0)
        rgb = color.astype(np.float32) * np.float32(1.0 / 255.0)
        if underwater:
            rgb *= UNDERWATER_TINT.astype(np.float32)
        idx = np.nonzero(f.reshape(-1) > 0)[0]
        if idx.size:
            flat = rgb.reshape(-1, 3)
            if underwater:
                target = (UNDERWATER_FOG * world.lighting.brightness)[None, :]
            else:
                dirs = self._rays.reshape(-1, 3)[idx] @ camera_rotation(pose.yaw, pose.pitch).T
                dirs /= self._ray_len.reshape(-1)[idx, None]
                target = self._sky(world, pose, dirs, ~geom.reshape(-1)[idx])
            ff = f.reshape(-1)[idx, None]
            flat[idx] = flat[idx] * (1 - ff) + target * ff
        return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
