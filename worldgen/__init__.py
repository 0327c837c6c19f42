"""mcloc worldgen: procedural blocky voxel worlds and their off-screen renderer.

>>> from worldgen import World, Renderer, Pose
>>> world = World(seed=3)
>>> with Renderer({"size": 128}) as r:
...     img = r.render(world, world.eye_pose(0.0, 0.0, yaw=0.0, pitch=0.0))
"""

from .blocks import BLOCKS, ID, block_name
from .config import ConfigError, RenderConfig, WorldConfig, from_dict, to_dict
from .lighting import PRESETS, Lighting
from .pose import EYE_HEIGHT, PITCH_RANGE, Pose, project, wrap_yaw
from .renderer import Renderer
from .terrain import BIOME_NAMES
from .world import World

__all__ = [
    "BIOME_NAMES", "BLOCKS", "EYE_HEIGHT", "ID", "PITCH_RANGE", "PRESETS", "ConfigError", "Lighting", "Pose",
    "RenderConfig", "Renderer", "World", "WorldConfig", "block_name", "from_dict", "project", "to_dict", "wrap_yaw",
]
