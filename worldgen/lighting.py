"""Per-world lighting: sky colours, sun direction and ambient level, baked into vertex colours.

Faces are shaded as Minecraft does (top brightest, east/west sides darkest, bottom darker still), scaled
by how much each face turns toward the sun and by the ambient level of the preset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Minecraft's fixed per-direction brightness: +z, -z, +x/-x, +y/-y.
FACE_NORMALS = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], dtype=np.float64)
DIRECTION_SHADE = np.array([1.0, 0.5, 0.6, 0.6, 0.8, 0.8])


@dataclass(frozen=True)
class Lighting:
    """A lighting preset: colours are RGB in [0, 1]; ``sun_azimuth``/``sun_elevation`` in degrees."""

    name: str
    zenith: tuple[float, float, float]
    horizon: tuple[float, float, float]
    sun_azimuth: float
    sun_elevation: float
    sun_color: tuple[float, float, float]
    ambient: float
    brightness: float
    cloud_color: tuple[float, float, float]
    cloud_cover_bonus: float = 0.0
    show_sun: bool = True

    @property
    def sun_direction(self) -> np.ndarray:
        a, e = math.radians(self.sun_azimuth), math.radians(self.sun_elevation)
        return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])

    def face_shades(self) -> np.ndarray:
        """(6, 3) RGB multiplier per face direction, in the order of ``FACE_NORMALS``."""
        lam = np.clip(FACE_NORMALS @ self.sun_direction, 0.0, 1.0)
        direct = (1.0 - self.ambient) * (0.35 + 0.65 * lam)
        light = (self.ambient + direct)[:, None] * np.array(self.sun_color)[None, :]
        return np.clip(self.brightness * DIRECTION_SHADE[:, None] * light, 0.0, 1.0)

    def cross_shade(self) -> np.ndarray:
        """RGB multiplier for billboard plants (lit like an average side face)."""
        return self.face_shades()[2:].mean(axis=0)


PRESETS: dict[str, Lighting] = {
    "morning": Lighting("morning", zenith=(0.45, 0.62, 0.92), horizon=(0.93, 0.80, 0.66), sun_azimuth=0.0,
                        sun_elevation=18.0, sun_color=(1.0, 0.9, 0.78), ambient=0.45, brightness=1.0,
                        cloud_color=(1.0, 0.9, 0.85)),
    "noon": Lighting("noon", zenith=(0.38, 0.58, 1.0), horizon=(0.70, 0.82, 1.0), sun_azimuth=160.0,
                     sun_elevation=70.0, sun_color=(1.0, 1.0, 1.0), ambient=0.5, brightness=1.0,
                     cloud_color=(1.0, 1.0, 1.0)),
    "evening": Lighting("evening", zenith=(0.25, 0.30, 0.55), horizon=(0.95, 0.55, 0.35), sun_azimuth=185.0,
                        sun_elevation=10.0, sun_color=(1.0, 0.72, 0.5), ambient=0.42, brightness=0.82,
                        cloud_color=(0.95, 0.7, 0.6)),
    "overcast": Lighting("overcast", zenith=(0.55, 0.58, 0.62), horizon=(0.74, 0.76, 0.78), sun_azimuth=90.0,
                         sun_elevation=50.0, sun_color=(0.92, 0.93, 0.95), ambient=0.8, brightness=0.85,
                         cloud_color=(0.82, 0.83, 0.85), cloud_cover_bonus=0.35, show_sun=False),
}
PRESET_NAMES = tuple(sorted(PRESETS))


def choose_lighting(name: str, rng: np.random.Generator) -> Lighting:
    """The named preset, or for "auto" a random preset with its sun azimuth jittered per world."""
    if name != "auto":
        return PRESETS[name]
    base = PRESETS[PRESET_NAMES[int(rng.integers(len(PRESET_NAMES)))]]
    jitter = float(rng.uniform(-40.0, 40.0))
    return Lighting(**{**base.__dict__, "sun_azimuth": (base.sun_azimuth + jitter) % 360.0})
