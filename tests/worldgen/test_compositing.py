"""The numpy compositing of a frame, without GL: sky where nothing was drawn, fog by distance, untouched
pixels near the camera, and the underwater look below the drawn water surface."""

from __future__ import annotations

import numpy as np

from worldgen import World
from worldgen import blocks as B
from worldgen.compositing import Compositor
from worldgen.config import RenderConfig
from worldgen.pose import Pose


def test_sky_fog_and_untouched_pixels() -> None:
    cfg = RenderConfig(size=16, view_distance=40.0)
    comp = Compositor(cfg)
    w = World(1, {"lighting": "noon"})
    pose = w.eye_pose(0.5, 0.5, 0.0, 0.0)
    assert not w.below_water_surface(pose.x, pose.y, pose.z)
    color = np.full((16, 16, 3), 100, np.uint8)
    z = np.zeros((16, 16), np.float32)
    z[:, :5] = 2.0                       # near geometry: kept exactly
    z[:, 5:10] = cfg.view_distance * 2   # beyond the fog's end: fully sky-coloured
    out = comp.composite(w, pose, color.copy(), z)
    assert np.array_equal(out[:, :5], color[:, :5])
    sky_far, sky_open = out[:, 5:10].astype(int), out[:, 10:].astype(int)
    assert np.abs(sky_far - 100).max() > 20 and np.abs(sky_open - 100).max() > 20
    assert np.abs(out[8, 7].astype(int) - out[8, 12].astype(int)).max() <= 3  # fogged far geometry = sky on that row


def test_underwater_tint_only_below_the_drawn_surface() -> None:
    cfg = RenderConfig(size=8)
    comp = Compositor(cfg)
    for seed in range(40):
        w = World(seed)
        x = y = k = None
        for gx in range(-60, 61, 4):
            col = w.column(gx + 0.5, 0.5)
            tops = [i for i in range(len(col) - 1) if B.LIQUID[col[i]] and col[i + 1] == B.AIR]
            if tops:
                x, y, k = gx + 0.5, 0.5, tops[-1]
                break
        if k is not None:
            break
    assert k is not None
    color = np.full((8, 8, 3), 200, np.uint8)
    z = np.full((8, 8), 1.0, np.float32)  # near geometry everywhere: only the underwater look changes it
    above = comp.composite(w, Pose(x, y, k + B.WATER_SURFACE + 0.01, 0.0, 0.0), color.copy(), z)
    below = comp.composite(w, Pose(x, y, k + B.WATER_SURFACE - 0.01, 0.0, 0.0), color.copy(), z)
    assert np.array_equal(above, color)
    assert below[..., 0].mean() < 150 and below[..., 2].mean() > below[..., 0].mean()
