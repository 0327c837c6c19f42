"""Frozen, validated configuration dataclasses for worlds and rendering.

Every config is a frozen dataclass with defaults; ``from_dict`` refuses unknown keys, and each class
validates its values at construction, so a bad configuration fails before any work starts.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from typing import Any, TypeVar

from mcloc.errors import McLocError
from mcloc.values import same_scalar_type

from .lighting import PRESETS

T = TypeVar("T")


class ConfigError(McLocError, ValueError):
    """A configuration value or key is invalid; ``key`` names it where known."""


def from_dict(cls: type[T], data: dict[str, Any] | None) -> T:
    """Build ``cls`` from a mapping, refusing keys that are not fields (with a suggestion)."""
    if data is not None and not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__} settings must be a mapping (a JSON object), got {data!r}")
    data = dict(data or {})
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = [k for k in data if k not in names]
    if unknown:
        hints = []
        for k in unknown:
            close = difflib.get_close_matches(k, names, n=1)
            hints.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise ConfigError(f"unknown {cls.__name__} key(s): {', '.join(hints)}; valid keys: {', '.join(names)}")
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name in data and f.default is not dataclasses.MISSING and not same_scalar_type(f.default, data[f.name]):
            raise ConfigError(f"{cls.__name__}.{f.name} must be {type(f.default).__name__} like its default "
                              f"{f.default!r}, got {data[f.name]!r}", key=f.name)
    return cls(**data)


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain-dict form of a config dataclass (for storing inside output files)."""
    return dataclasses.asdict(cfg)


def check(cond: bool, msg: str, key: str | None = None) -> None:
    """Raise :class:`ConfigError` with ``msg`` (and the config ``key`` it is about) unless ``cond``."""
    if not cond:
        raise ConfigError(msg, key=key)



def finite(name: str, v: float, key: str | None = None) -> None:
    """Refuse a value that is not a finite number."""
    check(isinstance(v, (int, float)) and math.isfinite(v), f"{name} must be a finite number, got {v!r}", key or name)



@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """How a world is generated. Distances are in blocks; the world is unbounded horizontally.

    Chunks of ``chunk_size`` x ``chunk_size`` columns are generated on demand as a pure function of
    (seed, config, chunk coordinates), so any part of the world is the same whichever order it is built in.
    """

    height: int = 128
    chunk_size: int = 32
    sea_level: int = 48
    biome_scale: float = 320.0
    terrain_scale: float = 72.0
    tree_density: float = 1.0
    plant_density: float = 1.0
    cloud_height: float = 132.0
    cloud_cover: float = 0.35
    lighting: str = "auto"

    def __post_init__(self) -> None:
        check(isinstance(self.height, int) and 32 <= self.height <= 256,
               f"height must be an int in [32, 256], got {self.height!r}")
        check(isinstance(self.chunk_size, int) and 8 <= self.chunk_size <= 128,
               f"chunk_size must be an int in [8, 128], got {self.chunk_size!r}")
        check(isinstance(self.sea_level, int) and 8 <= self.sea_level < self.height - 40,
               f"sea_level must be an int in [8, height-40), got {self.sea_level!r}")
        for name in ("biome_scale", "terrain_scale"):
            v = getattr(self, name)
            finite(name, v)
            check(v > 0, f"{name} must be > 0, got {v!r}")
        for name in ("tree_density", "plant_density"):
            v = getattr(self, name)
            finite(name, v)
            check(v >= 0, f"{name} must be >= 0, got {v!r}")
        finite("cloud_height", self.cloud_height)
        check(self.cloud_height >= self.height, f"cloud_height must be >= height ({self.height}), got {self.cloud_height!r}")
        finite("cloud_cover", self.cloud_cover)
        check(0 <= self.cloud_cover <= 1, f"cloud_cover must be in [0, 1], got {self.cloud_cover!r}")

        check(self.lighting == "auto" or self.lighting in PRESETS,
               f"lighting must be 'auto' or one of {sorted(PRESETS)}, got {self.lighting!r}")


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """How frames are rendered: square images of ``size`` pixels, vertical field of view in degrees."""

    size: int = 128
    fov: float = 70.0
    view_distance: float = 64.0
    fog_start: float = 0.6
    underwater_view: float = 10.0
    near: float = 0.05
    msaa: int = 0

    def __post_init__(self) -> None:
        check(isinstance(self.size, int) and not isinstance(self.size, bool) and self.size > 0,
               f"image size must be a positive int, got {self.size!r}")
        check(self.size <= 4096, f"image size must be <= 4096, got {self.size!r}")
        finite("fov", self.fov)
        check(0 < self.fov < 180, f"fov must be in (0, 180) degrees, got {self.fov!r}")
        finite("view_distance", self.view_distance)
        check(self.view_distance >= 8, f"view_distance must be >= 8 blocks, got {self.view_distance!r}")
        finite("fog_start", self.fog_start)
        check(0 <= self.fog_start < 1, f"fog_start (fraction of view distance) must be in [0, 1), got {self.fog_start!r}")
        finite("underwater_view", self.underwater_view)
        check(self.underwater_view > 0, f"underwater_view must be > 0, got {self.underwater_view!r}")
        finite("near", self.near)
        check(0 < self.near < 1, f"near must be in (0, 1), got {self.near!r}")
        check(self.msaa in (0, 2, 4, 8), f"msaa must be one of 0, 2, 4, 8 samples, got {self.msaa!r}")
