"""Block types: ids, names, physical properties and which texture tile each face uses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Block:
    """A block type. ``top``/``side``/``bottom`` name texture tiles; ``tint`` says which faces take the
    biome colour (grass and foliage are tinted per column, as in Minecraft)."""

    id: int
    name: str
    solid: bool = True       # collides with the player
    opaque: bool = True      # a full cube that hides its neighbours' faces
    kind: str = "cube"       # "cube", "cross" (billboard plant), "liquid", "none"
    top: str = ""
    side: str = ""
    bottom: str = ""
    tint_top: bool = False
    tint_side: bool = False


_BLOCKS = [
    Block(0, "air", solid=False, opaque=False, kind="none"),
    Block(1, "stone", top="stone", side="stone", bottom="stone"),
    Block(2, "dirt", top="dirt", side="dirt", bottom="dirt"),
    Block(3, "grass", top="grass_top", side="grass_side", bottom="dirt", tint_top=True),
    Block(4, "sand", top="sand", side="sand", bottom="sand"),
    Block(5, "water", solid=False, opaque=False, kind="liquid", top="water", side="water", bottom="water"),
    Block(6, "snowy_grass", top="snow", side="snow_side", bottom="dirt"),
    Block(7, "oak_log", top="log_top", side="oak_log", bottom="log_top"),
    Block(8, "oak_leaves", top="leaves", side="leaves", bottom="leaves", tint_top=True, tint_side=True),
    Block(9, "birch_log", top="log_top", side="birch_log", bottom="log_top"),
    Block(10, "birch_leaves", top="birch_leaves", side="birch_leaves", bottom="birch_leaves",
          tint_top=True, tint_side=True),
    Block(11, "spruce_log", top="log_top", side="spruce_log", bottom="log_top"),
    Block(12, "spruce_leaves", top="spruce_leaves", side="spruce_leaves", bottom="spruce_leaves"),
    Block(13, "cactus", top="cactus_top", side="cactus_side", bottom="cactus_top"),
    Block(14, "tall_grass", solid=False, opaque=False, kind="cross", side="tall_grass", tint_side=True),
    Block(15, "poppy", solid=False, opaque=False, kind="cross", side="poppy"),
    Block(16, "dandelion", solid=False, opaque=False, kind="cross", side="dandelion"),
    Block(17, "dead_bush", solid=False, opaque=False, kind="cross", side="dead_bush"),
    Block(18, "gravel", top="gravel", side="gravel", bottom="gravel"),
    Block(19, "sandstone", top="sandstone_top", side="sandstone", bottom="sandstone_top"),
    Block(20, "snow", top="snow", side="snow", bottom="snow"),
]

BLOCKS: tuple[Block, ...] = tuple(_BLOCKS)
BY_NAME: dict[str, Block] = {b.name: b for b in BLOCKS}
ID: dict[str, int] = {b.name: b.id for b in BLOCKS}
N_BLOCKS = len(BLOCKS)
assert all(b.id == i for i, b in enumerate(BLOCKS))

AIR, STONE, DIRT, GRASS, SAND, WATER = 0, 1, 2, 3, 4, 5

WATER_SURFACE = 0.875
"""Height within its block of a water surface (below the block's top, as in Minecraft): the mesher draws it
there, and :meth:`worldgen.world.World.below_water_surface` decides underwater views from it."""

SOLID = np.array([b.solid for b in BLOCKS], dtype=bool)
OPAQUE = np.array([b.opaque for b in BLOCKS], dtype=bool)
CROSS = np.array([b.kind == "cross" for b in BLOCKS], dtype=bool)
LIQUID = np.array([b.kind == "liquid" for b in BLOCKS], dtype=bool)


def block_name(block_id: int) -> str:
    """Name of a block id."""
    return BLOCKS[int(block_id)].name
