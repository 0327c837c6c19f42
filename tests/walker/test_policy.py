"""The blind random-walk policy: determinism, pose ranges, the stuck heuristic, labels and pruning."""

from __future__ import annotations

import numpy as np
import pytest

from walker.config import PolicyConfig
from walker.labels import denormalize, normalize, to_model_vector
from walker.policy import walk
from walker.scene import attempt_seeds, displacement, image_variation
from worldgen import World
from worldgen import blocks as B

from .test_physics import FLOOR


def test_same_seed_same_walk_and_different_seeds_differ() -> None:
    a = walk(World(3), np.random.default_rng(7))
    b = walk(World(3), np.random.default_rng(7))
    c = walk(World(3), np.random.default_rng(8))
    assert np.array_equal(a.poses, b.poses)
    assert not np.array_equal(a.poses, c.poses)


def test_poses_stay_in_the_papers_ranges() -> None:
    pol = PolicyConfig(frames=100)
    for s in range(3):
        t = walk(World(s), np.random.default_rng(s), policy=pol)
        assert t.poses.shape == (100, 5)
        assert np.all(t.poses[:, 3] >= -180) and np.all(t.poses[:, 3] < 180)
        assert np.all(t.poses[:, 4] >= -20) and np.all(t.poses[:, 4] <= 30)


def test_camera_is_at_eye_height_above_the_ground_it_stands_on() -> None:
    w = World(0)
    t = walk(w, np.random.default_rng(0))
    feet = t.poses[:, 2] - 1.62
    standing = [abs(f - w.ground_height(x, y)) < 1e-6 for (x, y), f in zip(t.poses[:, :2], feet, strict=True)]
    on_block_top = np.abs(feet - np.round(feet)) < 1e-6
    # Most recorded frames stand on a block top (the rest are mid-jump, on a slope edge or swimming).
    assert np.mean(on_block_top) > 0.6 and np.mean(standing) > 0.3


def test_a_walled_pit_triggers_the_stuck_heuristic() -> None:
    w = World(1)
    for cx in (-1, 0):
        for cy in (-1, 0):
            vox = w.chunk(cx, cy).padded
            vox[:] = B.AIR
            vox[:, :, :FLOOR + 4] = B.STONE
    for x in range(-1, 2):  # a 3x3 hole, 4 deep, around the spawn column (0.5, 0.5)
        for y in range(-1, 2):
            ch = w.chunk(x // 32, y // 32)
            ch.padded[x - ch.cx * 32 + 1, y - ch.cy * 32 + 1, FLOOR:FLOOR + 4] = B.AIR
    t = walk(w, np.random.default_rng(0), policy=PolicyConfig(frames=30, spawn_radius=0.0))
    assert t.stuck_events > 5 and t.jumps > 0
    assert displacement(t) < 3.0
    assert np.all(t.poses[:, 2] - 1.62 < FLOOR + 1.3)  # it never climbs out


def test_normalization_round_trip_and_centring() -> None:
    rng = np.random.default_rng(0)
    raw = np.column_stack([rng.normal(100, 10, 50), rng.normal(-40, 10, 50), rng.normal(70, 2, 50),
                           rng.uniform(-180, 180, 50), rng.uniform(-20, 30, 50)])
    norm, c = normalize(raw, 32.0)
    assert norm.dtype == np.float32
    assert np.allclose(norm[:, :3].mean(0), 0, atol=1e-6)
    assert np.allclose(norm[:, 3:], raw[:, 3:], atol=1e-4)  # angles stay degrees
    assert np.allclose(denormalize(norm, 32.0, c), raw, atol=1e-4)


def test_model_vector() -> None:
    v = to_model_vector(np.array([[0.1, 0.2, 0.3, 90.0, -30.0]], dtype=np.float32))
    assert v.shape == (1, 7)
    assert np.allclose(v[0], [0.1, 0.2, 0.3, 1.0, 0.0, -0.5, np.sqrt(3) / 2], atol=1e-6)


def test_pruning_measures() -> None:
    same = np.full((10, 32, 32, 3), 120, np.uint8)
    assert image_variation(same) == 0.0
    rng = np.random.default_rng(0)
    varied = rng.integers(0, 255, (10, 32, 32, 3), dtype=np.uint8)
    assert image_variation(varied) > 12.0


def test_attempt_seeds_depend_only_on_master_scene_and_attempt() -> None:
    assert attempt_seeds(0, 5, 0) == attempt_seeds(0, 5, 0)
    assert len({attempt_seeds(0, i, j) for i in range(20) for j in range(3)}) == 60
    assert attempt_seeds(1, 5, 0) != attempt_seeds(0, 5, 0)
    with pytest.raises(ValueError):
        World(-1)
