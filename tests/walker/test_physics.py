"""Player physics in a real world whose chunk (0, 0) is carved into a test arena."""

from __future__ import annotations

import numpy as np
import pytest

from walker.config import PhysicsConfig
from walker.physics import Physics, Player
from worldgen import World
from worldgen import blocks as B

FLOOR = 60  # the arena floor's top face


def arena(walls: list[tuple[int, int, int]] = (), water: tuple[int, int, int, int, int] | None = None) -> World:
    """A real world with chunk (0, 0) replaced by flat stone up to z=FLOOR, plus given wall columns
    (x, y, height above the floor) and an optional water pool (x0, x1, y0, y1, depth)."""
    w = World(1)
    ch = w.chunk(0, 0)
    vox = ch.padded
    vox[:] = B.AIR
    vox[:, :, :FLOOR] = B.STONE
    for x, y, h in walls:
        vox[x + 1, y + 1, FLOOR:FLOOR + h] = B.STONE
    if water:
        x0, x1, y0, y1, d = water
        vox[x0 + 1:x1 + 1, y0 + 1:y1 + 1, FLOOR - d:FLOOR] = B.WATER
    return w


def settle(ph: Physics, p: Player, ticks: int = 60) -> None:
    for _ in range(ticks):
        ph.tick(p, 0.0, forward=False, jump=False)


def test_falls_and_stands_exactly_on_the_floor() -> None:
    ph = Physics(arena())
    p = Player(np.array([10.5, 10.5, FLOOR + 5.0]))
    settle(ph, p)
    assert p.on_ground
    assert p.pos[2] == pytest.approx(FLOOR, abs=1e-9)


def test_walking_speed_is_minecrafts() -> None:
    ph = Physics(arena())
    p = Player(np.array([2.5, 10.5, float(FLOOR)]))
    settle(ph, p, 2)
    for _ in range(30):  # reach terminal speed
        ph.tick(p, 0.0, forward=True, jump=False)
    x0 = p.pos[0]
    for _ in range(20):
        ph.tick(p, 0.0, forward=True, jump=False)
    speed = (p.pos[0] - x0) / (20 * ph.config.tick_s)
    assert speed == pytest.approx(4.317, rel=0.01)
    assert p.pos[1] == pytest.approx(10.5)  # yaw 0 walks along +x only


def test_yaw_90_walks_along_plus_y() -> None:
    ph = Physics(arena())
    p = Player(np.array([10.5, 2.5, float(FLOOR)]))
    for _ in range(20):
        ph.tick(p, 90.0, forward=True, jump=False)
    assert p.pos[1] > 5.0 and abs(p.pos[0] - 10.5) < 1e-6


def test_jump_peaks_near_1_25_blocks() -> None:
    ph = Physics(arena())
    p = Player(np.array([10.5, 10.5, float(FLOOR)]))
    settle(ph, p, 2)
    ph.tick(p, 0.0, forward=False, jump=True)
    peak = p.pos[2]
    for _ in range(30):
        ph.tick(p, 0.0, forward=False, jump=False)
        peak = max(peak, p.pos[2])
    assert 1.2 < peak - FLOOR < 1.3
    assert p.on_ground and p.pos[2] == pytest.approx(FLOOR)


def test_walls_stop_the_player_at_their_face() -> None:
    wall = [(15, y, 3) for y in range(0, 32)]
    ph = Physics(arena(wall))
    p = Player(np.array([10.5, 10.5, float(FLOOR)]))
    for _ in range(60):
        ph.tick(p, 0.0, forward=True, jump=False)
    assert p.pos[0] == pytest.approx(15 - 0.3, abs=1e-6)
    assert p.hit_wall
    # A 3-high wall cannot be jumped over either.
    for _ in range(60):
        ph.tick(p, 0.0, forward=True, jump=True)
    assert p.pos[0] < 15


def test_one_block_step_needs_a_jump() -> None:
    step = [(x, y, 1) for x in range(15, 32) for y in range(0, 32)]
    ph = Physics(arena(step))
    p = Player(np.array([10.5, 10.5, float(FLOOR)]))
    for _ in range(60):
        ph.tick(p, 0.0, forward=True, jump=False)
    assert p.pos[0] < 15 and p.pos[2] == pytest.approx(FLOOR)
    for _ in range(30):
        ph.tick(p, 0.0, forward=True, jump=True)
    settle(ph, p, 30)
    assert p.pos[0] > 15.5 and p.pos[2] == pytest.approx(FLOOR + 1)


def test_water_sinks_slowly_and_swimming_rises() -> None:
    ph = Physics(arena(water=(4, 28, 4, 28, 10)))
    p = Player(np.array([16.5, 16.5, FLOOR - 1.0]))
    zs = []
    for _ in range(10):
        ph.tick(p, 0.0, forward=False, jump=False)
        zs.append(p.pos[2])
    assert p.in_water
    sink = -(zs[-1] - zs[-2])
    assert 0 < sink <= 0.1 + 1e-9  # terminal sinking speed 0.02 * 0.8 / 0.2 = 0.08 blocks/tick
    z_low = p.pos[2]
    for _ in range(20):
        ph.tick(p, 0.0, forward=False, jump=True)
    assert p.pos[2] > z_low + 0.5


def test_random_inputs_never_put_the_box_inside_blocks() -> None:
    """Over a real generated world, whatever the inputs, the player never overlaps a solid block."""
    w = World(5)
    ph = Physics(w, PhysicsConfig())
    rng = np.random.default_rng(0)
    x, y = 3.5, 7.5
    p = Player(np.array([x, y, w.ground_height(x, y) + 0.5]))
    settle(ph, p, 40)
    yaw = 0.0
    for _ in range(1500):
        yaw += rng.normal(0, 20)
        ph.tick(p, yaw, forward=rng.random() < 0.9, jump=rng.random() < 0.2)
        assert ph.box_free(p.pos)
