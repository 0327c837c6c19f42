"""The pose convention: the single source of truth for how a 5-DoF pose maps to a camera.

x, y are horizontal (blocks), z is up; yaw in degrees, 0 looks along +x and increases toward +y
(counter-clockwise seen from above); pitch in degrees, positive looks up; roll is always 0. A pose's
(x, y, z) is the camera (eye) position, which sits ``EYE_HEIGHT`` above the player's feet. Images are
square, with the vertical field of view from :class:`worldgen.config.RenderConfig` (70 degrees by default).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EYE_HEIGHT = 1.62
PITCH_RANGE = (-20.0, 30.0)


def wrap_yaw(yaw: float | np.ndarray) -> float | np.ndarray:
    """Wrap degrees into [-180, 180)."""
    return (np.asarray(yaw) + 180.0) % 360.0 - 180.0 if isinstance(yaw, np.ndarray) else (yaw + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class Pose:
    """A camera pose: eye position in blocks, yaw and pitch in degrees."""

    x: float
    y: float
    z: float
    yaw: float
    pitch: float

    def __post_init__(self) -> None:
        for name in ("x", "y", "z", "yaw", "pitch"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
                raise ValueError(f"pose {name} must be a finite number, got {v!r}")
        if not -90.0 <= float(self.pitch) <= 90.0:
            raise ValueError(f"pose pitch must be in [-90, 90] degrees, got {self.pitch!r}")

    @classmethod
    def from_array(cls, a: np.ndarray | list[float]) -> Pose:
        """Pose from (x, y, z, yaw, pitch)."""
        v = np.asarray(a, dtype=np.float64).reshape(-1)
        if v.shape != (5,):
            raise ValueError(f"a pose is 5 numbers (x, y, z, yaw, pitch), got shape {np.shape(a)}")
        return cls(*(float(t) for t in v))

    def to_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z, self.yaw, self.pitch], dtype=np.float64)

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z], dtype=np.float64)

    def forward(self) -> np.ndarray:
        """Unit view direction in world coordinates."""
        return forward_vector(self.yaw, self.pitch)

    def camera_to_world(self) -> np.ndarray:
        """4x4 OpenGL camera pose (camera looks along its -Z, +Y up, +X right) in world coordinates."""
        m = np.eye(4)
        m[:3, :3] = camera_rotation(self.yaw, self.pitch)
        m[:3, 3] = self.position
        return m


def forward_vector(yaw: float, pitch: float) -> np.ndarray:
    """Unit view direction for yaw/pitch in degrees."""
    y, p = math.radians(yaw), math.radians(pitch)
    return np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])


def camera_rotation(yaw: float, pitch: float) -> np.ndarray:
    """3x3 rotation whose columns are the camera's right, up and backward axes in world coordinates."""
    f = forward_vector(yaw, pitch)
    yr = math.radians(yaw)
    right = np.array([math.sin(yr), -math.cos(yr), 0.0])
    up = np.cross(right, f)
    return np.stack([right, up, -f], axis=1)


def focal_pixels(size: int, fov_deg: float) -> float:
    """Focal length in pixels of a square image with vertical field of view ``fov_deg``."""
    return 0.5 * size / math.tan(math.radians(fov_deg) / 2.0)


def project(pose: Pose, points: np.ndarray, size: int, fov_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3) to pixel coordinates (col, row) with row 0 at the top.

    Returns (pixels (N, 2), in_front (N,) bool). Pixel centres sit at integer + 0.5.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    rot = camera_rotation(pose.yaw, pose.pitch)
    cam = (pts - pose.position) @ rot  # coordinates along right, up, backward
    depth = -cam[:, 2]
    f = focal_pixels(size, fov_deg)
    with np.errstate(divide="ignore", invalid="ignore"):
        col = size / 2.0 + f * cam[:, 0] / depth
        row = size / 2.0 - f * cam[:, 1] / depth
    return np.stack([col, row], axis=1), depth > 0


def pixel_rays(size: int, fov_deg: float) -> np.ndarray:
    """Camera-space ray directions (size, size, 3) through pixel centres, z = -1 (row 0 at the top)."""
    f = focal_pixels(size, fov_deg)
    c = (np.arange(size) + 0.5 - size / 2.0) / f
    xs, ys = np.meshgrid(c, -c)
    return np.stack([xs, ys, -np.ones_like(xs)], axis=-1)


def camera_record(size: int, fov_deg: float) -> dict:
    """The camera of every frame, as stored in shards and the manifest: enough for a plain HDF5 reader to
    project a world point into a frame (docs/dataset.md has the formula)."""
    f = focal_pixels(size, fov_deg)
    return {
        "image_size": [int(size), int(size)],
        "fov_deg": {"vertical": float(fov_deg), "horizontal": float(fov_deg)},
        "focal_px": f,
        "principal_point_px": [size / 2.0, size / 2.0],
        "pixels": "(col, row), row 0 at the top; pixel (c, r) covers [c, c + 1) x [r, r + 1), centre (c + 0.5, r + 0.5)",
        "axes": "x, y horizontal and z up, in blocks; a pose's (x, y, z) is the eye",
        "eye_height": EYE_HEIGHT,
        "yaw": "degrees; 0 looks along +x, increasing toward +y (counter-clockwise seen from above)",
        "pitch": "degrees; positive looks up; roll is always 0",
        "camera_axes": "forward = (cos p cos y, cos p sin y, sin p), right = (sin y, -cos y, 0), up = right x forward",
        "projection": "d = point - eye; col = cx + f (d . right) / (d . forward); row = cy - f (d . up) / (d . forward)",
    }
