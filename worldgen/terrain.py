"""Column fields (biomes, heights, tints) and chunk voxel generation, as pure functions of coordinates.

Everything here is a function of (seed, WorldConfig, world coordinates), so a chunk built alone equals the
same region built as part of any larger one. Trees that straddle chunk borders are found by looking at
candidate positions in a margin around the region.
"""

from __future__ import annotations

import numpy as np

from . import blocks as B
from .config import WorldConfig
from .noise import fbm, fields, ridged, uniform2

OCEAN, PLAINS, FOREST, DESERT, SNOWY, BEACH = range(6)
BIOME_NAMES = ("ocean", "plains", "forest", "desert", "snowy_mountains", "beach")

# (base height above sea level, relief amplitude) for ocean, plains, forest, desert, snowy mountains.
_BASE = np.array([-14.0, 3.0, 5.0, 3.0, 14.0])
_AMP = np.array([5.0, 5.0, 8.0, 6.0, 44.0])
_GRASS_TINT = np.array([[0.47, 0.72, 0.36], [0.55, 0.77, 0.33], [0.36, 0.62, 0.24], [0.74, 0.72, 0.40],
                        [0.50, 0.66, 0.52]])
_FOLIAGE_TINT = np.array([[0.40, 0.63, 0.28], [0.45, 0.68, 0.26], [0.30, 0.55, 0.18], [0.62, 0.62, 0.30],
                          [0.42, 0.58, 0.42]])
_TREE_CELL = 5
_TREE_MARGIN = 3  # widest canopy radius plus one


def _sig(v: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-v))


def _salt(seed: int, k: int) -> int:
    return (seed * 1000003 + k * 7919) & 0x7FFFFFFFFFFF


class Columns:
    """Per-column fields of a rectangular region: biome weights, ground height, surface biome, tints."""

    def __init__(self, seed: int, cfg: WorldConfig, xs: np.ndarray, ys: np.ndarray):
        x = np.asarray(xs, dtype=np.float64) + 0.5
        y = np.asarray(ys, dtype=np.float64) + 0.5
        bs, ts = cfg.biome_scale, cfg.terrain_scale
        req = [("fbm", x / bs, y / bs, _salt(seed, 1), 3), ("fbm", x / bs + 31.7, y / bs - 12.1, _salt(seed, 2), 3),
               ("fbm", x / (1.3 * bs), y / (1.3 * bs), _salt(seed, 3), 4), ("fbm", x / ts, y / ts, _salt(seed, 4), 5),
               ("ridged", x / (1.6 * ts), y / (1.6 * ts), _salt(seed, 5), 4),
               ("fbm", x / 64.0, y / 64.0, _salt(seed, 6), 3)]
        if x.size <= 256:  # scattered points (tree candidates): one batched noise call
            f_t, f_m, f_c, f_detail, f_ridge, f_lake = fields(req)
        else:  # a region: per-field calls use the lattice-table fast path
            f_t, f_m, f_c, f_detail, f_ridge, f_lake = [(fbm if k == "fbm" else ridged)(a, b, sd, o) for k, a, b, sd, o in req]
        t = np.clip(3.2 * f_t, -1, 1)
        m = np.clip(3.2 * f_m, -1, 1)
        c = np.clip(3.0 * f_c, -1, 1)
        ocean = _sig((-0.3 - c) / 0.07)
        desert = _sig((t - 0.12) / 0.07) * _sig((0.05 - m) / 0.07)
        snowy = _sig((-0.5 - t) / 0.07)
        forest = _sig((m - 0.15) / 0.07) * (1 - desert) * (1 - snowy)
        plains = (1 - desert) * (1 - snowy) * (1 - forest)
        land = np.stack([plains, forest, desert, snowy], axis=-1)
        land /= land.sum(axis=-1, keepdims=True)
        w = np.concatenate([ocean[..., None], land * (1 - ocean)[..., None]], axis=-1)
        self.weights = w

        detail = 2.2 * f_detail
        ridge = f_ridge
        relief = np.stack([detail, detail, detail, detail, 0.15 * detail + ridge], axis=-1)
        h = cfg.sea_level + (w * _BASE).sum(-1) + (w * _AMP * relief).sum(-1)
        lake = 3.0 * f_lake
        lake_w = np.clip((lake - 0.45) / 0.3, 0, 1) * (w[..., PLAINS] + w[..., FOREST])
        h = h - 11.0 * lake_w * lake_w * (3 - 2 * lake_w)
        self.height = np.clip(np.floor(h), 4, cfg.height - 24).astype(np.int32)

        jitter = 0.12 * (uniform2(np.floor(x).astype(np.int64), np.floor(y).astype(np.int64), _salt(seed, 7)) - 0.5)
        dom = np.argmax(w + jitter[..., None] * (w > 0.05), axis=-1).astype(np.int8)
        shore = (self.height <= cfg.sea_level + 1) & (dom != OCEAN) & (dom != SNOWY)
        dom = np.where(shore, BEACH, dom)
        dom = np.where((self.height < cfg.sea_level) & (dom == BEACH) & (self.height < cfg.sea_level - 3), OCEAN, dom)
        self.biome = dom.astype(np.int8)
        self.grass_tint = w @ _GRASS_TINT
        self.foliage_tint = w @ _FOLIAGE_TINT


def _surface(cols: Columns, cfg: WorldConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(top block, soil block, soil depth) per column."""
    h, bio, sea = cols.height, cols.biome, cfg.sea_level
    top = np.full(h.shape, B.GRASS, dtype=np.uint8)
    soil = np.full(h.shape, B.DIRT, dtype=np.uint8)
    depth = np.full(h.shape, 3, dtype=np.int32)
    sandy = (bio == DESERT) | (bio == BEACH) | ((h <= sea) & (h >= sea - 5))
    top[sandy] = B.SAND
    soil[sandy] = B.SAND
    deep = h < sea - 5
    top[deep] = B.ID["gravel"]
    soil[deep] = B.ID["gravel"]
    desert = bio == DESERT
    soil[desert] = B.ID["sandstone"]
    depth[desert] = 5
    # Steep mountain sides show bare stone; high ground and cold biomes carry snow.
    steep = np.zeros(h.shape, dtype=bool)
    if h.ndim == 2 and h.shape[0] > 2 and h.shape[1] > 2:
        hh = h.astype(np.int32)
        d = np.zeros(h.shape, dtype=np.int32)
        d[1:-1, 1:-1] = np.maximum.reduce([np.abs(hh[1:-1, 1:-1] - hh[:-2, 1:-1]), np.abs(hh[1:-1, 1:-1] - hh[2:, 1:-1]),
                                           np.abs(hh[1:-1, 1:-1] - hh[1:-1, :-2]), np.abs(hh[1:-1, 1:-1] - hh[1:-1, 2:])])
        steep = (d >= 3) & (h > sea + 12)
    top[steep] = B.STONE
    snow = ((bio == SNOWY) & (h > sea + 1) & ~steep) | (h > sea + 40)
    top[snow] = B.ID["snowy_grass"]
    top[snow & steep] = B.ID["snow"]
    return top, soil, depth


def fill_columns(cols: Columns, cfg: WorldConfig) -> np.ndarray:
    """Voxels (nx, ny, height) of terrain and water for the columns, without trees or plants."""
    h = cols.height[..., None]
    z = np.arange(cfg.height, dtype=np.int32)[None, None, :]
    top, soil, depth = _surface(cols, cfg)
    vox = np.zeros(cols.height.shape + (cfg.height,), dtype=np.uint8)
    vox[z < h] = B.STONE
    soil_mask = (z < h - 1) & (z >= h - 1 - depth[..., None])
    vox = np.where(soil_mask, soil[..., None], vox)
    vox = np.where(z == h - 1, top[..., None], vox)
    vox[(z >= h) & (z < cfg.sea_level)] = B.WATER
    vox[..., 0] = B.STONE
    return vox


def _tree_template(kind: str, trunk: int) -> np.ndarray:
    """Rows of (dx, dy, dz, block, is_trunk) for a tree standing on (0, 0), trunk base at dz = 0."""
    rows = []
    log, leaf = {"oak": ("oak_log", "oak_leaves"), "birch": ("birch_log", "birch_leaves"),
                 "spruce": ("spruce_log", "spruce_leaves")}[kind]
    if kind in ("oak", "birch"):
        for dz in range(trunk - 3, trunk + 1):
            r = 2 if dz < trunk - 1 else 1
            for dx in range(-r, r + 1):
                for dy in range(-r, r + 1):
                    corner = abs(dx) == r and abs(dy) == r
                    if corner and (r == 1 and dz == trunk or r == 2 and dz == trunk - 2):
                        continue
                    rows.append((dx, dy, dz, B.ID[leaf], 0))
    else:
        top = trunk + 1
        for dz in range(2, top + 1):
            k = top - dz
            r = 0 if k == 0 else (1 if k % 2 == 1 else min(2, 1 + k // 4))
            for dx in range(-r, r + 1):
                for dy in range(-r, r + 1):
                    if r == 2 and abs(dx) == 2 and abs(dy) == 2:
                        continue
                    rows.append((dx, dy, dz, B.ID[leaf], 0))
    for dz in range(trunk):
        rows.append((0, 0, dz, B.ID[log], 1))
    return np.array(rows, dtype=np.int32)


_TEMPLATES = {(k, t): _tree_template(k, t) for k in ("oak", "birch") for t in (4, 5, 6)}
_TEMPLATES.update({("spruce", t): _tree_template("spruce", t) for t in (6, 7, 8, 9)})
_TREE_PROB = np.array([0.0, 0.06, 0.75, 0.0, 0.22, 0.0])
_CACTUS_PROB = 0.09


def _trees_in(seed: int, cfg: WorldConfig, x0: int, y0: int, x1: int, y1: int) -> list[tuple[int, int, int, str, int]]:
    """Trees and cacti (x, y, ground z, kind, height) whose blocks may fall inside [x0, x1) x [y0, y1)."""
    cs = _TREE_CELL
    ci = np.arange((x0 - _TREE_MARGIN) // cs, (x1 + _TREE_MARGIN) // cs + 1)
    cj = np.arange((y0 - _TREE_MARGIN) // cs, (y1 + _TREE_MARGIN) // cs + 1)
    gi, gj = np.meshgrid(ci, cj, indexing="ij")
    gi, gj = gi.ravel(), gj.ravel()
    px = gi * cs + (uniform2(gi, gj, _salt(seed, 11)) * cs).astype(np.int64)
    py = gj * cs + (uniform2(gi, gj, _salt(seed, 12)) * cs).astype(np.int64)
    inside = (px >= x0 - _TREE_MARGIN) & (px < x1 + _TREE_MARGIN) & (py >= y0 - _TREE_MARGIN) & (py < y1 + _TREE_MARGIN)
    px, py, gi, gj = px[inside], py[inside], gi[inside], gj[inside]
    if px.size == 0:
        return []
    cols = Columns(seed, cfg, px, py)
    top, _, _ = _surface(cols, cfg)
    u = uniform2(gi, gj, _salt(seed, 13))
    kind_u = uniform2(gi, gj, _salt(seed, 14))
    size_u = uniform2(gi, gj, _salt(seed, 15))
    land = cols.height > cfg.sea_level
    out = []
    for k in range(px.size):
        bio = int(cols.biome[k])
        if not land[k]:
            continue
        if top[k] in (B.GRASS, B.ID["snowy_grass"]) and u[k] < _TREE_PROB[bio] * cfg.tree_density:
            if bio == SNOWY or (bio == PLAINS and cols.weights[k, SNOWY + 1 - 1] > 0.3):
                kind, sizes = "spruce", (6, 7, 8, 9)
            else:
                kind, sizes = ("birch" if kind_u[k] < (0.35 if bio == FOREST else 0.15) else "oak"), (4, 5, 6)
            out.append((int(px[k]), int(py[k]), int(cols.height[k]), kind, sizes[int(size_u[k] * len(sizes))]))
        elif top[k] == B.SAND and bio == DESERT and u[k] < _CACTUS_PROB * cfg.tree_density:
            out.append((int(px[k]), int(py[k]), int(cols.height[k]), "cactus", 1 + int(size_u[k] * 3)))
    return out


def _place_trees(vox: np.ndarray, trees: list, x0: int, y0: int) -> None:
    nx, ny, nz = vox.shape
    leaf_rows, trunk_rows = [], []
    for tx, ty, gz, kind, size in trees:
        if kind == "cactus":
            t = np.array([(0, 0, dz, B.ID["cactus"], 1) for dz in range(size)], dtype=np.int32)
        else:
            t = _TEMPLATES[(kind, size)]
        pts = t.copy()
        pts[:, 0] += tx - x0
        pts[:, 1] += ty - y0
        pts[:, 2] += gz
        leaf_rows.append(pts[pts[:, 4] == 0])
        trunk_rows.append(pts[pts[:, 4] == 1])
    for rows, only_air in ((leaf_rows, True), (trunk_rows, False)):
        if not rows:
            continue
        p = np.concatenate(rows)
        ok = (p[:, 0] >= 0) & (p[:, 0] < nx) & (p[:, 1] >= 0) & (p[:, 1] < ny) & (p[:, 2] >= 0) & (p[:, 2] < nz)
        p = p[ok]
        if only_air:
            cur = vox[p[:, 0], p[:, 1], p[:, 2]]
            p = p[(cur == B.AIR) | B.CROSS[cur]]
        vox[p[:, 0], p[:, 1], p[:, 2]] = p[:, 3].astype(np.uint8)


def _place_plants(vox: np.ndarray, cols: Columns, seed: int, cfg: WorldConfig, xs: np.ndarray, ys: np.ndarray) -> None:
    h = cols.height
    if h.max() >= cfg.height:
        return
    ix, iy = np.meshgrid(np.arange(h.shape[0]), np.arange(h.shape[1]), indexing="ij")
    below = vox[ix, iy, h - 1]
    above = vox[ix, iy, h]
    u = uniform2(xs, ys, _salt(seed, 21))
    v = uniform2(xs, ys, _salt(seed, 22))
    bio = cols.biome
    pd = cfg.plant_density
    grass_p = np.select([bio == PLAINS, bio == FOREST, bio == BEACH], [0.28, 0.16, 0.03], 0.0) * pd
    flower_p = np.select([bio == PLAINS, bio == FOREST], [0.03, 0.015], 0.0) * pd
    plant = np.zeros(h.shape, dtype=np.uint8)
    on_grass = (below == B.GRASS) & (above == B.AIR) & (h >= cfg.sea_level)
    plant[on_grass & (u < grass_p)] = B.ID["tall_grass"]
    fl = on_grass & (u >= grass_p) & (u < grass_p + flower_p)
    plant[fl] = np.where(v[fl] < 0.5, B.ID["poppy"], B.ID["dandelion"])
    bush = (below == B.SAND) & (above == B.AIR) & (bio == DESERT) & (u < 0.012 * pd)
    plant[bush] = B.ID["dead_bush"]
    m = plant > 0
    vox[ix[m], iy[m], h[m]] = plant[m]


def generate_region(seed: int, cfg: WorldConfig, x0: int, y0: int, nx: int, ny: int) -> tuple[np.ndarray, Columns]:
    """Voxels (nx, ny, height) of the region starting at block (x0, y0), with its column fields."""
    xs, ys = np.meshgrid(np.arange(x0, x0 + nx), np.arange(y0, y0 + ny), indexing="ij")
    cols = Columns(seed, cfg, xs, ys)
    vox = fill_columns(cols, cfg)
    _place_trees(vox, _trees_in(seed, cfg, x0, y0, x0 + nx, y0 + ny), x0, y0)
    _place_plants(vox, cols, seed, cfg, xs, ys)
    return vox, cols
