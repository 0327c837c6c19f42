"""The numpy half of a frame: sky gradient, square sun, flat clouds, distance fog and the underwater look,
composited from the rendered colour and depth. Testable without GL: it needs only the frame's colour, its
depth (distance along the view axis) and the camera."""

from __future__ import annotations

from typing import Any

import numpy as np

from .config import RenderConfig
from .pose import Pose, camera_rotation, pixel_rays
from .world import World

UNDERWATER_FOG = np.array([0.09, 0.20, 0.45])
UNDERWATER_TINT = np.array([0.55, 0.70, 1.0])
SUN_COLOR = np.array([1.0, 0.98, 0.82])
CLOUD_VIEW = 420.0  # horizontal distance (blocks) over which clouds fade into the horizon


class Compositor:
    """Composites frames of one camera (size and field of view of ``config``)."""

    def __init__(self, config: RenderConfig):
        self.config = config
        rays = pixel_rays(config.size, config.fov)
        self._ray_len = np.linalg.norm(rays, axis=-1).astype(np.float32)
        self._unit_rays = (rays / self._ray_len[..., None]).reshape(-1, 3).astype(np.float32)

    def sky(self, world: World, pose: Pose, dirs: np.ndarray, open_sky: np.ndarray) -> np.ndarray:
        """Sky colour (n, 3) float32 along unit rays ``dirs`` (n, 3): gradient, square sun, and clouds on the
        rays flagged ``open_sky`` (nothing drawn in front: terrain is always below the cloud plane)."""
        light = world.lighting
        dz = dirs[:, 2]
        k = np.clip(dz * np.float32(1.0 / 0.55), 0.0, 1.0)
        k **= np.float32(0.8)
        hor = np.asarray(light.horizon, dtype=np.float32)
        sky = hor + k[:, None] * (np.asarray(light.zenith, dtype=np.float32) - hor)
        if light.show_sun:
            basis = sun_basis(light).astype(np.float32)
            near = np.flatnonzero(dirs @ basis[0] > 0.99)  # the sun square lies within 0.08 rad of its centre
            if near.size:
                proj = dirs[near] @ basis[1:].T
                sky[near[(np.abs(proj[:, 0]) < 0.055) & (np.abs(proj[:, 1]) < 0.055)]] = SUN_COLOR
        up = np.flatnonzero(open_sky & (dz > 0.02))
        if up.size:
            d = dirs[up]
            tz = (world.config.cloud_height - pose.z) / d[:, 2]
            cloudy = world.clouds_at(pose.x + tz * d[:, 0], pose.y + tz * d[:, 1])
            up, tz, d = up[cloudy], tz[cloudy], d[cloudy]
            hd = tz * np.sqrt(np.maximum(0.0, 1.0 - d[:, 2] ** 2))
            a = (0.85 * (1.0 - np.clip(hd * (1.0 / CLOUD_VIEW), 0.0, 1.0) ** 2))[:, None]
            sky[up] = sky[up] * (1 - a) + np.asarray(light.cloud_color, dtype=np.float32) * a
        return sky

    def composite(self, world: World, pose: Pose, color: np.ndarray, zbuf: np.ndarray) -> np.ndarray:
        """Blend fog and sky into the rendered colour, on the pixels that need it only: the others keep
        their rendered value exactly."""
        c = self.config
        underwater = world.below_water_surface(pose.x, pose.y, pose.z)
        out = np.ascontiguousarray(color)
        flat = out.reshape(-1, 3)
        z = zbuf.reshape(-1)
        dist = z * self._ray_len.reshape(-1)
        fs, fe = (0.0, c.underwater_view) if underwater else (c.fog_start * c.view_distance, c.view_distance)
        if underwater:
            idx = np.arange(z.size)  # the tint touches every pixel
        else:
            idx = np.flatnonzero((z == 0) | (dist > fs))
        if idx.size == 0:
            return out
        geom = z[idx] > 0
        f = np.where(geom, np.clip((dist[idx] - fs) * np.float32(1.0 / (fe - fs)), 0.0, 1.0), 1.0).astype(np.float32)
        rgb = flat[idx].astype(np.float32) * np.float32(1.0 / 255.0)
        if underwater:
            rgb *= UNDERWATER_TINT.astype(np.float32)
            target = (UNDERWATER_FOG * world.lighting.brightness).astype(np.float32)[None, :]
        else:
            dirs = self._unit_rays[idx] @ camera_rotation(pose.yaw, pose.pitch).T.astype(np.float32)
            target = self.sky(world, pose, dirs, ~geom)
        ff = f[:, None]
        rgb = rgb * (1 - ff) + target * ff
        flat[idx] = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return out


def sun_basis(light: Any) -> np.ndarray:
    """Rows: the sun direction and two axes across it (the sun is a square in those axes)."""
    s = np.asarray(light.sun_direction, dtype=np.float64)
    a1 = np.cross(s, [0.0, 0.0, 1.0])
    a1 /= np.linalg.norm(a1)
    return np.stack([s, a1, np.cross(a1, s)])
