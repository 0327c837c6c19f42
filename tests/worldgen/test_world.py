"""World generation: determinism, features across seeds, queries agree with the voxel array."""

from __future__ import annotations

import numpy as np
import pytest

from worldgen import ID, World
from worldgen import blocks as B
from worldgen.config import ConfigError
from worldgen.terrain import BIOME_NAMES


def test_same_seed_same_voxels_and_order_independent() -> None:
    a, b = World(5), World(5)
    va, oa = a.voxels(-40, -40, 40, 40)
    # Build b's chunks in a different order first: the region must still be identical.
    b.chunk(1, 1)
    b.chunk(-2, 0)
    vb, ob = b.voxels(-40, -40, 40, 40)
    assert oa == ob == (-40, -40, 0)
    assert np.array_equal(va, vb)


def test_different_seeds_differ() -> None:
    va, _ = World(1).voxels(0, 0, 64, 64)
    vb, _ = World(2).voxels(0, 0, 64, 64)
    assert (va != vb).mean() > 0.01


def test_queries_match_voxel_array() -> None:
    w = World(3)
    vox, (x0, y0, _) = w.voxels(-20, -20, 20, 20)
    rng = np.random.default_rng(0)
    for _ in range(200):
        i, j, k = rng.integers(0, 40), rng.integers(0, 40), rng.integers(0, w.config.height)
        assert w.block_at(x0 + i + 0.3, y0 + j + 0.7, k + 0.5) == vox[i, j, k]
    xs = rng.integers(-20, 20, 100)
    ys = rng.integers(-20, 20, 100)
    zs = rng.integers(0, w.config.height, 100)
    assert np.array_equal(w.blocks_at(xs, ys, zs), vox[xs - x0, ys - y0, zs])
    for i, j in [(0, 0), (5, 31), (39, 2)]:
        col = vox[i, j]
        top = np.nonzero(B.SOLID[col])[0].max() + 1
        assert w.ground_height(x0 + i, y0 + j) == top
        assert w.is_solid(x0 + i, y0 + j, top - 0.5)
        assert not w.is_solid(x0 + i, y0 + j, top + 0.5)


def test_layers_stone_under_dirt_under_grass_and_water_to_sea_level() -> None:
    w = World(11)
    vox, _ = w.voxels(-64, -64, 64, 64)
    sea = w.config.sea_level
    # Water never sits above the sea level, and every column is stone at the bottom.
    assert not (vox[:, :, sea:] == B.WATER).any()
    assert (vox[:, :, 0] == B.STONE).all()
    grass = np.argwhere(vox == B.GRASS)
    assert len(grass) > 100
    i, j, k = grass[len(grass) // 2]
    assert vox[i, j, k - 1] == B.DIRT
    assert vox[i, j, 1] == B.STONE


def test_every_biome_and_feature_appears_over_seeds() -> None:
    biomes: set[str] = set()
    seen: set[int] = set()
    clouds = 0
    for seed in range(4):
        w = World(seed)
        cols = w.columns(-300, -300, 300, 300)
        biomes |= {BIOME_NAMES[b] for b in np.unique(cols.biome)}
        vox, _ = w.voxels(-96, -96, 96, 96)
        seen |= set(np.unique(vox).tolist())
        clouds += int(w.cloud_map.sum())
    assert biomes == set(BIOME_NAMES)
    for name in ("water", "sand", "grass", "snowy_grass", "stone", "oak_log", "oak_leaves", "birch_log",
                 "spruce_log", "spruce_leaves", "cactus", "tall_grass", "poppy", "dandelion"):
        assert ID[name] in seen, name
    assert clouds > 0


def test_trees_have_trunks_under_canopies_across_chunk_borders() -> None:
    w = World(2)
    vox, _ = w.voxels(-128, -128, 128, 128)
    logs = np.argwhere(np.isin(vox, [ID["oak_log"], ID["birch_log"], ID["spruce_log"]]))
    assert len(logs) > 20
    # A log's column below it reaches the ground: log or soil, never air (no floating trunks).
    for i, j, k in logs[:: max(1, len(logs) // 50)]:
        below = vox[i, j, k - 1]
        assert below != B.AIR
    # Leaves exist on both sides of a chunk border somewhere (trees are not clipped by chunks).
    n = w.chunk_size
    leaves = np.isin(vox, [ID["oak_leaves"], ID["birch_leaves"], ID["spruce_leaves"]])
    border = [128 % n + n * t for t in range(256 // n) if 0 < 128 % n + n * t < 256]
    assert any((leaves[b - 1] & leaves[b]).any() for b in border)


@pytest.mark.parametrize("bad", [{"hieght": 64}, {"sea_level": -1}, {"cloud_cover": 2.0},
                                 {"lighting": "midnight"}, {"terrain_scale": float("nan")}])
def test_bad_world_config_fails_at_construction(bad: dict) -> None:
    with pytest.raises(ConfigError) as e:
        World(0, bad)
    key = list(bad)[0]
    assert key in str(e.value) or "did you mean" in str(e.value)


def test_unknown_key_suggests_the_right_one() -> None:
    with pytest.raises(ConfigError, match="did you mean 'height'"):
        World(0, {"heigth": 64})
    with pytest.raises(ValueError, match="seed"):
        World(-1)
