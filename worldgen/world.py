"""The voxel ``World``: generated on demand in chunks from (seed, config), with block queries.

The world is unbounded horizontally: any chunk is a pure function of (seed, config, chunk coordinates),
built the first time something looks at it and kept in a bounded cache. Block (i, j, k) in world integer
coordinates occupies [i, i+1) x [j, j+1) x [k, k+1); z runs from 0 to ``config.height``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import blocks as B
from .config import WorldConfig, from_dict
from .lighting import Lighting, choose_lighting
from .noise import fbm, uniform2
from .pose import EYE_HEIGHT, Pose
from .terrain import BIOME_NAMES, Columns, generate_region

CLOUD_CELL = 12       # blocks per cloud cell, as Minecraft's cloud texture
CLOUD_TILE = 256      # the cloud map repeats every 256 cells (3072 blocks), as Minecraft's does


@dataclass
class Chunk:
    """A chunk's voxels with one block of padding on each horizontal side, and its column fields."""

    cx: int
    cy: int
    padded: np.ndarray          # (n+2, n+2, height) uint8
    height: np.ndarray          # (n+2, n+2) ground height (top of the highest terrain block)
    biome: np.ndarray           # (n+2, n+2) int8 biome index
    grass_tint: np.ndarray
    foliage_tint: np.ndarray

    @property
    def blocks(self) -> np.ndarray:
        """The chunk's own voxels (n, n, height), a view without padding."""
        return self.padded[1:-1, 1:-1]


class World:
    """A procedurally generated voxel world. Create with ``World(seed, config)`` or ``World.generate``."""

    def __init__(self, seed: int, config: WorldConfig | dict[str, Any] | None = None, cache_chunks: int = 1024):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"world seed must be a non-negative int, got {seed!r}")
        self.seed = int(seed)
        self.config = config if isinstance(config, WorldConfig) else from_dict(WorldConfig, config)
        rng = np.random.default_rng([self.seed, 0x11])
        self.lighting: Lighting = choose_lighting(self.config.lighting, rng)
        self._cache: OrderedDict[tuple[int, int], Chunk] = OrderedDict()
        self._cache_chunks = max(16, int(cache_chunks))
        self._clouds: np.ndarray | None = None

    @classmethod
    def generate(cls, seed: int, config: WorldConfig | dict[str, Any] | None = None) -> World:
        """Same as ``World(seed, config)``: generation is lazy and deterministic."""
        return cls(seed, config)

    # -- chunks --------------------------------------------------------------------------------
    @property
    def chunk_size(self) -> int:
        return self.config.chunk_size

    def chunk(self, cx: int, cy: int) -> Chunk:
        """The chunk covering blocks [cx*n, (cx+1)*n) x [cy*n, (cy+1)*n), generated if needed."""
        key = (int(cx), int(cy))
        ch = self._cache.get(key)
        if ch is not None:
            self._cache.move_to_end(key)
            return ch
        n = self.chunk_size
        vox, cols = generate_region(self.seed, self.config, key[0] * n - 1, key[1] * n - 1, n + 2, n + 2)
        ch = Chunk(key[0], key[1], vox, cols.height, cols.biome, cols.grass_tint, cols.foliage_tint)
        self._cache[key] = ch
        while len(self._cache) > self._cache_chunks:
            self._cache.popitem(last=False)
        return ch

    # -- queries -------------------------------------------------------------------------------
    def blocks_at(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Block ids at integer (or floored float) coordinates; air above the world, stone below it."""
        xi = np.floor(np.asarray(x)).astype(np.int64)
        yi = np.floor(np.asarray(y)).astype(np.int64)
        zi = np.floor(np.asarray(z)).astype(np.int64)
        xi, yi, zi = np.broadcast_arrays(xi, yi, zi)
        out = np.zeros(xi.shape, dtype=np.uint8)
        n = self.chunk_size
        cx, cy = xi // n, yi // n
        inside = (zi >= 0) & (zi < self.config.height)
        out[zi < 0] = B.STONE
        keys = np.stack([cx[inside], cy[inside]], axis=-1)
        if keys.size:
            uniq, inv = np.unique(keys.reshape(-1, 2), axis=0, return_inverse=True)
            xs, ys, zs = xi[inside], yi[inside], zi[inside]
            vals = np.empty(xs.shape, dtype=np.uint8)
            for u, (a, b) in enumerate(uniq):
                m = inv.reshape(-1) == u
                ch = self.chunk(int(a), int(b))
                vals[m] = ch.padded[xs[m] - a * n + 1, ys[m] - b * n + 1, zs[m]]
            out[inside] = vals
        return out

    def block_at(self, x: float, y: float, z: float) -> int:
        """Block id at a point (the block containing it)."""
        n = self.chunk_size
        xi, yi, zi = math.floor(x), math.floor(y), math.floor(z)
        if zi < 0:
            return B.STONE
        if zi >= self.config.height:
            return B.AIR
        ch = self.chunk(xi // n, yi // n)
        return int(ch.padded[xi - ch.cx * n + 1, yi - ch.cy * n + 1, zi])

    def block_name_at(self, x: float, y: float, z: float) -> str:
        return B.block_name(self.block_at(x, y, z))

    def is_solid(self, x: float, y: float, z: float) -> bool:
        """True if the block at the point collides with the player."""
        return bool(B.SOLID[self.block_at(x, y, z)])

    def is_water(self, x: float, y: float, z: float) -> bool:
        return bool(B.LIQUID[self.block_at(x, y, z)])

    def eye_pose(self, x: float, y: float, yaw: float = 0.0, pitch: float = 0.0) -> Any:
        """The eye pose of a player standing at (x, y): on the ground, or floating with its feet at the drawn
        surface of the sea where that is higher (the one definition of "standing here")."""
        feet = max(self.ground_height(x, y), self.config.sea_level - 1 + B.WATER_SURFACE)
        return Pose(x, y, feet + EYE_HEIGHT, yaw, pitch)

    def below_water_surface(self, x: float, y: float, z: float) -> bool:
        """Whether a point (a camera's eye) is under water as drawn: in a water block, and below the surface
        the mesher draws at ``WATER_SURFACE`` of that block, which it draws only where the block above is
        neither water nor opaque (otherwise the water fills the whole block)."""
        if not self.is_water(x, y, z):
            return False
        above = self.block_at(x, y, z + 1.0)
        if B.LIQUID[above] or B.OPAQUE[above]:
            return True
        return z - math.floor(z) < B.WATER_SURFACE

    def column(self, x: float, y: float) -> np.ndarray:
        """All blocks of the column containing (x, y), bottom to top."""
        n = self.chunk_size
        xi, yi = math.floor(x), math.floor(y)
        ch = self.chunk(xi // n, yi // n)
        return ch.padded[xi - ch.cx * n + 1, yi - ch.cy * n + 1]

    def ground_height(self, x: float, y: float) -> float:
        """Height of the top face of the highest solid block in the column (where a player would stand)."""
        col = B.SOLID[self.column(x, y)]
        idx = np.nonzero(col)[0]
        return float(idx[-1] + 1) if idx.size else 0.0

    def terrain_height(self, x: float, y: float) -> int:
        """Top of the terrain (without trees) in the column."""
        n = self.chunk_size
        xi, yi = math.floor(x), math.floor(y)
        ch = self.chunk(xi // n, yi // n)
        return int(ch.height[xi - ch.cx * n + 1, yi - ch.cy * n + 1])

    def biome_at(self, x: float, y: float) -> str:
        """Name of the biome of the column containing (x, y)."""
        n = self.chunk_size
        xi, yi = math.floor(x), math.floor(y)
        ch = self.chunk(xi // n, yi // n)
        return BIOME_NAMES[int(ch.biome[xi - ch.cx * n + 1, yi - ch.cy * n + 1])]

    def voxels(self, x0: int, y0: int, x1: int, y1: int) -> tuple[np.ndarray, tuple[int, int, int]]:
        """Dense voxels of blocks [x0, x1) x [y0, y1) x [0, height) and their origin (x0, y0, 0).

        Array element [i, j, k] is the block occupying [x0+i, x0+i+1) x [y0+j, y0+j+1) x [k, k+1).
        """
        if x1 <= x0 or y1 <= y0:
            raise ValueError(f"empty voxel region [{x0}, {x1}) x [{y0}, {y1})")
        n = self.chunk_size
        out = np.zeros((x1 - x0, y1 - y0, self.config.height), dtype=np.uint8)
        for cx in range(x0 // n, (x1 - 1) // n + 1):
            for cy in range(y0 // n, (y1 - 1) // n + 1):
                ch = self.chunk(cx, cy)
                ax0, ay0 = max(x0, cx * n), max(y0, cy * n)
                ax1, ay1 = min(x1, (cx + 1) * n), min(y1, (cy + 1) * n)
                out[ax0 - x0 : ax1 - x0, ay0 - y0 : ay1 - y0] = ch.blocks[ax0 - cx * n : ax1 - cx * n,
                                                                           ay0 - cy * n : ay1 - cy * n]
        return out, (x0, y0, 0)

    def columns(self, x0: int, y0: int, x1: int, y1: int) -> Columns:
        """Column fields (height, biome, weights) of a region, computed directly."""
        xs, ys = np.meshgrid(np.arange(x0, x1), np.arange(y0, y1), indexing="ij")
        return Columns(self.seed, self.config, xs, ys)

    # -- clouds --------------------------------------------------------------------------------
    @property
    def cloud_map(self) -> np.ndarray:
        """(256, 256) bool cloud cover of cells of 12 x 12 blocks; it repeats every 3072 blocks."""
        if self._clouds is None:
            i, j = np.meshgrid(np.arange(CLOUD_TILE), np.arange(CLOUD_TILE), indexing="ij")
            # Periodic noise: sample on a torus so the tile repeats seamlessly.
            a, b = 2 * np.pi * i / CLOUD_TILE, 2 * np.pi * j / CLOUD_TILE
            r = CLOUD_TILE / (2 * np.pi * 9.0)
            v = 2.5 * fbm(r * np.cos(a) + 3 * r * np.cos(b), r * np.sin(a) + 3 * r * np.sin(b), self.seed + 31, 3)
            v += 0.5 * (uniform2(i, j, self.seed + 32) - 0.5)
            cover = min(1.0, self.config.cloud_cover + self.lighting.cloud_cover_bonus)
            self._clouds = v > np.quantile(v, 1.0 - cover) if cover > 0 else np.zeros_like(v, dtype=bool)
        return self._clouds

    def clouds_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Cloud cover above world points (bool)."""
        ci = np.floor(np.asarray(x) / CLOUD_CELL).astype(np.int64) % CLOUD_TILE
        cj = np.floor(np.asarray(y) / CLOUD_CELL).astype(np.int64) % CLOUD_TILE
        return self.cloud_map[ci, cj]

    def render(self, pose: Any, renderer: Any = None, depth: bool = False) -> Any:
        """Render this world from ``pose`` with ``renderer`` (a shared :class:`worldgen.Renderer`)."""
        if renderer is None:
            raise ValueError("World.render needs a worldgen.Renderer; create one and reuse it across frames")
        return renderer.render(self, pose, depth=depth)
