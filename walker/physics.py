"""Minecraft-like player physics: an axis-aligned box with gravity, jumps, water and block collision.

The player is a ``width x width x height`` box whose position is the centre of its bottom face (the feet).
Each tick moves it along z, then x, then y; a move along one axis stops at the first solid block face it
would cross (no walking through walls, no falling through floors). There is no automatic step-up, so a
full block can only be climbed by jumping, as in Minecraft without auto-jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from worldgen import blocks as B
from worldgen.world import World

from .config import PhysicsConfig

_EPS = 1e-7
_SOLID = B.SOLID.tolist()
_LIQUID = B.LIQUID.tolist()


@dataclass
class Player:
    """The player's state: feet position, velocity (blocks/tick) and contact flags."""

    pos: np.ndarray
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    on_ground: bool = False
    in_water: bool = False
    hit_wall: bool = False

    def copy(self) -> Player:
        return Player(self.pos.copy(), self.vel.copy(), self.on_ground, self.in_water, self.hit_wall)


class Physics:
    """Steps a :class:`Player` through a :class:`World` one tick at a time."""

    def __init__(self, world: World, config: PhysicsConfig | None = None):
        self.world = world
        self.config = config or PhysicsConfig()
        self._half = self.config.width / 2

    # -- queries ---------------------------------------------------------------------------------
    def _solid(self, x: int, y: int, z: int) -> bool:
        return _SOLID[self.world.block_at(x, y, z)]

    def box_free(self, pos: np.ndarray) -> bool:
        """True if the player's box at feet position ``pos`` overlaps no solid block."""
        h, ht = self._half, self.config.height
        for ix in range(math.floor(pos[0] - h + _EPS), math.floor(pos[0] + h - _EPS) + 1):
            for iy in range(math.floor(pos[1] - h + _EPS), math.floor(pos[1] + h - _EPS) + 1):
                for iz in range(math.floor(pos[2] + _EPS), math.floor(pos[2] + ht - _EPS) + 1):
                    if self._solid(ix, iy, iz):
                        return False
        return True

    def in_water(self, pos: np.ndarray) -> bool:
        """The body is in water when the block at 0.4 above the feet is water (Minecraft's swim check)."""
        return _LIQUID[self.world.block_at(pos[0], pos[1], pos[2] + 0.4)]

    def _sweep(self, pos: np.ndarray, axis: int, d: float) -> float:
        """How far the box can move along ``axis`` by ``d`` before touching a solid block."""
        if d == 0.0:
            return 0.0
        lo = [pos[0] - self._half, pos[1] - self._half, pos[2]]
        hi = [pos[0] + self._half, pos[1] + self._half, pos[2] + self.config.height]
        others = [a for a in range(3) if a != axis]
        ranges = [range(math.floor(lo[a] + _EPS), math.floor(hi[a] - _EPS) + 1) for a in others]
        if d > 0:
            cells = range(math.floor(hi[axis] - _EPS) + 1, math.floor(hi[axis] + d - _EPS) + 1)
        else:
            cells = range(math.floor(lo[axis] + _EPS) - 1, math.floor(lo[axis] + d + _EPS) - 1, -1)
        idx = [0, 0, 0]
        for c in cells:
            idx[axis] = c
            for u in ranges[0]:
                idx[others[0]] = u
                for v in ranges[1]:
                    idx[others[1]] = v
                    if self._solid(idx[0], idx[1], idx[2]):
                        return max(0.0, c - hi[axis]) if d > 0 else min(0.0, c + 1 - lo[axis])
        return d

    # -- stepping --------------------------------------------------------------------------------
    def tick(self, p: Player, yaw_deg: float, forward: bool, jump: bool) -> None:
        """Advance one tick with the given inputs (walk toward ``yaw_deg`` if ``forward``; hold jump)."""
        c = self.config
        wish = np.zeros(2)
        if forward:
            a = math.radians(yaw_deg)
            wish[:] = (math.cos(a), math.sin(a))
        p.in_water = self.in_water(p.pos)
        v = p.vel
        if p.in_water:
            v[:2] = v[:2] * c.water_friction + c.water_accel * wish
            v[2] = v[2] * c.water_drag - c.water_gravity
            if jump:
                v[2] += c.swim_up
                # Climbing out at a shore: Minecraft boosts a swimmer pushing against a wall.
                if p.hit_wall and self.box_free(p.pos + np.array([0.0, 0.0, 0.6])):
                    v[2] = c.water_exit_velocity
        else:
            if p.on_ground:
                v[:2] = v[:2] * c.ground_friction + c.ground_accel * wish
                if jump:
                    v[2] = c.jump_velocity
            else:
                v[:2] = v[:2] * c.air_friction + c.air_accel * wish
        p.hit_wall = False
        for axis in (2, 0, 1):
            d = self._sweep(p.pos, axis, float(v[axis]))
            if d != v[axis]:
                if axis == 2:
                    p.on_ground = v[2] < 0
                else:
                    p.hit_wall = True
                v[axis] = 0.0
            elif axis == 2:
                p.on_ground = v[2] == 0.0 and self._sweep(p.pos, 2, -1e-3) == 0.0
            p.pos[axis] += d
        if not p.in_water:
            v[2] = (v[2] - c.gravity) * c.air_drag
