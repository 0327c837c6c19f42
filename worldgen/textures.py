"""Procedural 16x16 block textures packed into one RGBA atlas, sampled nearest-neighbour.

Every tile is drawn from a fixed seed, so every world and every machine gets the same pixels. Tinted tiles
(grass tops, leaves, tall grass) are drawn in grey-green and coloured per column by the biome tint.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

TILE = 16
ATLAS_TILES = 8  # 8 x 8 tiles = 128 x 128 pixels

TILE_NAMES = (
    "stone", "dirt", "grass_top", "grass_side", "sand", "water", "snow", "snow_side",
    "oak_log", "log_top", "leaves", "birch_log", "birch_leaves", "spruce_log", "spruce_leaves",
    "cactus_side", "cactus_top", "tall_grass", "poppy", "dandelion", "dead_bush", "gravel",
    "sandstone", "sandstone_top",
)
TILE_INDEX = {n: i for i, n in enumerate(TILE_NAMES)}


def _speckle(rng: np.random.Generator, base: tuple[int, int, int], spread: float, levels: int = 4) -> np.ndarray:
    """A tile of quantized brightness noise around ``base`` (Minecraft textures use few shades)."""
    k = rng.integers(-levels // 2, levels - levels // 2, size=(TILE, TILE)) / levels
    rgb = np.array(base, dtype=np.float64)[None, None, :] * (1.0 + spread * k[..., None])
    return np.clip(rgb, 0, 255)


def _rgba(rgb: np.ndarray, alpha: np.ndarray | None = None) -> np.ndarray:
    a = np.full(rgb.shape[:2], 255.0) if alpha is None else alpha
    return np.concatenate([rgb, a[..., None]], axis=-1).astype(np.uint8)


def _plant(rng: np.random.Generator, stem: tuple[int, int, int], head: tuple[int, int, int] | None,
           blades: int) -> np.ndarray:
    rgb = np.zeros((TILE, TILE, 3))
    alpha = np.zeros((TILE, TILE))
    for _ in range(blades):
        c = int(rng.integers(2, TILE - 2))
        top = int(rng.integers(3 if head is None else 6, 10))
        for r in range(top, TILE):
            cc = min(TILE - 1, max(0, c + int(round((r - top) * rng.uniform(-0.3, 0.3)))))
            rgb[r, cc] = np.array(stem) * rng.uniform(0.8, 1.1)
            alpha[r, cc] = 255
    if head is not None:
        c = TILE // 2
        for dr in range(-2, 2):
            for dc in range(-2, 2):
                if abs(dr + 0.5) + abs(dc + 0.5) <= 2.5:
                    rgb[5 + dr, c + dc] = np.array(head) * rng.uniform(0.8, 1.05)
                    alpha[5 + dr, c + dc] = 255
    return _rgba(np.clip(rgb, 0, 255), alpha)


def _tile(name: str, rng: np.random.Generator) -> np.ndarray:
    if name == "stone":
        return _rgba(_speckle(rng, (125, 125, 125), 0.25))
    if name == "dirt":
        return _rgba(_speckle(rng, (134, 96, 67), 0.3))
    if name == "grass_top":
        return _rgba(_speckle(rng, (200, 200, 200), 0.22))
    if name == "grass_side":
        t = _speckle(rng, (134, 96, 67), 0.3)
        edge = 3 + rng.integers(0, 3, size=TILE)
        green = _speckle(rng, (96, 150, 56), 0.2)
        for c in range(TILE):
            t[: edge[c], c] = green[: edge[c], c]
        return _rgba(t)
    if name == "sand":
        return _rgba(_speckle(rng, (219, 207, 163), 0.1))
    if name == "water":
        return _rgba(_speckle(rng, (60, 95, 200), 0.15))
    if name == "snow":
        return _rgba(_speckle(rng, (242, 248, 250), 0.05))
    if name == "snow_side":
        t = _speckle(rng, (134, 96, 67), 0.3)
        edge = 3 + rng.integers(0, 3, size=TILE)
        white = _speckle(rng, (240, 246, 248), 0.05)
        for c in range(TILE):
            t[: edge[c], c] = white[: edge[c], c]
        return _rgba(t)
    if name in ("oak_log", "spruce_log", "birch_log"):
        base = {"oak_log": (102, 81, 50), "spruce_log": (58, 40, 24), "birch_log": (215, 215, 205)}[name]
        t = _speckle(rng, base, 0.15)
        stripes = rng.random(TILE) < 0.35
        t[:, stripes] *= 0.75
        if name == "birch_log":
            for _ in range(6):
                r, c = int(rng.integers(0, TILE)), int(rng.integers(0, TILE - 3))
                t[r, c : c + int(rng.integers(2, 4))] = (40, 40, 35)
        return _rgba(t)
    if name == "log_top":
        yy, xx = np.mgrid[0:TILE, 0:TILE] - 7.5
        rings = (np.floor(np.hypot(yy, xx)) % 3 == 0)
        t = _speckle(rng, (170, 136, 82), 0.1)
        t[rings] *= 0.78
        t[np.hypot(yy, xx) > 7.2] = (102, 81, 50)
        return _rgba(t)
    if name in ("leaves", "birch_leaves", "spruce_leaves"):
        base = {"leaves": (175, 175, 175), "birch_leaves": (185, 190, 175), "spruce_leaves": (60, 95, 60)}[name]
        t = _speckle(rng, base, 0.35)
        holes = rng.random((TILE, TILE)) < 0.18
        t[holes] *= 0.35
        return _rgba(t)
    if name == "cactus_side":
        t = _speckle(rng, (70, 130, 50), 0.15)
        t[:, [1, 6, 10, 14]] *= 0.7
        spikes = rng.random((TILE, TILE)) < 0.05
        t[spikes] = (20, 30, 15)
        return _rgba(t)
    if name == "cactus_top":
        t = _speckle(rng, (95, 150, 65), 0.12)
        t[[0, -1], :] *= 0.7
        t[:, [0, -1]] *= 0.7
        return _rgba(t)
    if name == "tall_grass":
        return _plant(rng, (190, 190, 190), None, 9)
    if name == "poppy":
        return _plant(rng, (60, 120, 40), (200, 30, 30), 1)
    if name == "dandelion":
        return _plant(rng, (60, 120, 40), (240, 220, 40), 1)
    if name == "dead_bush":
        return _plant(rng, (120, 85, 40), None, 5)
    if name == "gravel":
        return _rgba(_speckle(rng, (130, 124, 120), 0.45, levels=6))
    if name == "sandstone":
        t = _speckle(rng, (216, 203, 155), 0.08)
        t[[4, 9, 13], :] *= 0.88
        return _rgba(t)
    if name == "sandstone_top":
        return _rgba(_speckle(rng, (222, 210, 164), 0.07))
    raise KeyError(name)


@lru_cache(maxsize=1)
def atlas() -> np.ndarray:
    """The texture atlas, (128, 128, 4) uint8, tile i at row i // 8, column i % 8."""
    out = np.zeros((TILE * ATLAS_TILES, TILE * ATLAS_TILES, 4), dtype=np.uint8)
    for i, name in enumerate(TILE_NAMES):
        rng = np.random.default_rng(1000 + i)
        r, c = divmod(i, ATLAS_TILES)
        out[r * TILE : (r + 1) * TILE, c * TILE : (c + 1) * TILE] = _tile(name, rng)
    out.setflags(write=False)
    return out


def tile_uv(index: int) -> tuple[float, float, float, float]:
    """(u0, v0, u1, v1) of a tile in OpenGL texture coordinates (v up), inset half a texel against bleeding."""
    r, c = divmod(index, ATLAS_TILES)
    size = TILE * ATLAS_TILES
    inset = 0.5 / size
    u0 = c * TILE / size + inset
    u1 = (c + 1) * TILE / size - inset
    # Image row 0 is the top of the atlas; with pyrender's upload, v = 1 is image row 0.
    v1 = 1.0 - r * TILE / size - inset
    v0 = 1.0 - (r + 1) * TILE / size + inset
    return u0, v0, u1, v1
