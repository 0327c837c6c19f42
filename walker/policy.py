"""The paper's blind random-walk policy (appendix A), driving the player physics.

The policy never looks at images: it only knows whether it moved. So a whole trajectory can be simulated
before anything is rendered, and a walk that fails the displacement test costs no rendering.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from worldgen import blocks as B
from worldgen.pose import wrap_yaw
from worldgen.world import World

from .config import PhysicsConfig, PolicyConfig
from .physics import Physics, Player


@dataclass
class Trajectory:
    """A recorded walk: one raw 5-DoF eye pose per frame (x, y, z, yaw, pitch; blocks and degrees)."""

    poses: np.ndarray          # (frames, 5) float64
    underwater: np.ndarray     # (frames,) bool: the eye is below the drawn water surface
    stuck_events: int          # times no motion was detected
    jumps: int
    ticks: int


def _reflect(v: float, lo: float, hi: float) -> float:
    span = hi - lo
    t = (v - lo) % (2 * span)
    return lo + (t if t <= span else 2 * span - t)


def spawn(world: World, physics: Physics, policy: PolicyConfig, rng: np.random.Generator) -> Player:
    """A random start above the ground, dropped until it lands (or floats in water), as the paper does."""
    for _ in range(policy.spawn_tries):
        x, y = rng.uniform(-policy.spawn_radius, policy.spawn_radius, size=2)
        x, y = math.floor(x) + 0.5, math.floor(y) + 0.5
        col = world.column(x, y)
        top = np.nonzero(col != B.AIR)[0]
        if top.size and not B.LIQUID[col[top[-1]]]:
            break
    z = world.ground_height(x, y) + policy.spawn_drop
    p = Player(pos=np.array([x, y, z], dtype=np.float64))
    for _ in range(policy.settle_ticks):
        physics.tick(p, 0.0, forward=False, jump=False)
        if p.on_ground or (p.in_water and abs(p.vel[2]) < 1e-3):
            break
    p.vel[:] = 0.0
    return p


def walk(world: World, rng: np.random.Generator, physics_cfg: PhysicsConfig | None = None,
         policy: PolicyConfig | None = None) -> Trajectory:
    """Simulate one blind random walk in ``world``; every random choice comes from ``rng``."""
    policy = policy or PolicyConfig()
    phys = Physics(world, physics_cfg)
    eye = phys.config.eye_height
    p = spawn(world, phys, policy, rng)
    yaw = float(rng.uniform(-180.0, 180.0))
    pitch = float(rng.uniform(*policy.pitch_start))
    lo, hi = policy.pitch_range
    poses = np.empty((policy.frames, 5), dtype=np.float64)
    under = np.empty(policy.frames, dtype=bool)
    stuck = jumps = ticks = 0

    def big_turn() -> float:
        mag = float(rng.uniform(*policy.big_turn_deg))
        return mag if rng.random() < 0.5 else -mag

    def go(jump: bool) -> float:
        nonlocal ticks
        start = p.pos[:2].copy()
        swim = p.in_water and rng.random() < policy.swim_prob
        for t in range(policy.walk_ticks):
            phys.tick(p, yaw, forward=True, jump=(jump and t == 0) or (p.in_water and (swim or jump)))
        ticks += policy.walk_ticks
        return float(np.hypot(*(p.pos[:2] - start)))

    for i in range(policy.frames):
        yaw += float(rng.normal(0.0, policy.small_turn_deg))
        if rng.random() < policy.big_turn_prob:
            yaw += big_turn()
        yaw = float(wrap_yaw(yaw))
        moved = go(jump=False)
        if moved < policy.stuck_distance:
            stuck += 1
            if rng.random() < policy.stuck_jump_prob:
                jumps += 1
                go(jump=True)
            else:
                yaw = float(wrap_yaw(yaw + big_turn()))
                go(jump=False)
        pitch = _reflect(pitch + float(rng.normal(0.0, policy.pitch_step_deg)), lo, hi)
        poses[i] = (p.pos[0], p.pos[1], p.pos[2] + eye, yaw, pitch)
        under[i] = world.below_water_surface(p.pos[0], p.pos[1], p.pos[2] + eye)
    return Trajectory(poses=poses, underwater=under, stuck_events=stuck, jumps=jumps, ticks=ticks)
