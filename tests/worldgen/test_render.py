"""Real off-screen rendering: determinism, the pose convention, fog, underwater, config errors, leaks."""

from __future__ import annotations

import gc
import math
import os

import numpy as np
import psutil
import pytest

from worldgen import EYE_HEIGHT, Pose, Renderer, World, project
from worldgen.config import ConfigError


def _pose_on_ground(w: World, x: float = 0.5, y: float = 0.5, yaw: float = 0.0, pitch: float = 0.0) -> Pose:
    return Pose(x, y, max(w.ground_height(x, y), w.config.sea_level) + EYE_HEIGHT, yaw, pitch)


def test_image_is_rgb_uint8_and_deterministic(renderer: Renderer) -> None:
    w = World(4)
    p = _pose_on_ground(w, yaw=33.0, pitch=5.0)
    a = renderer.render(w, p)
    renderer.render(World(9), _pose_on_ground(World(9)))  # another world in between
    b = renderer.render(World(4), p)
    assert a.shape == (64, 64, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    c = renderer.render(World(5), _pose_on_ground(World(5), yaw=33.0, pitch=5.0))
    assert not np.array_equal(a, c)
    img, depth = renderer.render(w, p, depth=True)
    assert np.array_equal(img, a) and depth.shape == (64, 64) and (depth > 0).any()


def _sky_fraction(renderer: Renderer, w: World, pose: Pose) -> float:
    _, depth = renderer.render(w, pose, depth=True)
    return float((depth == 0).mean())


def test_pitching_up_shows_more_sky(renderer: Renderer) -> None:
    w = World(7, {"lighting": "noon"})
    fr = [_sky_fraction(renderer, w, _pose_on_ground(w, yaw=yaw, pitch=p)) for yaw in (0, 120, 240) for p in (-20, 0, 30)]
    for k in range(3):
        lo, mid, hi = fr[3 * k : 3 * k + 3]
        assert lo <= mid <= hi
        assert hi > lo


def test_yaw_step_moves_content_by_fov_fraction_in_convention_direction() -> None:
    """Yaw increases counter-clockwise seen from above: turning left moves the picture to the right."""
    size, fov, d = 96, 70.0, 6.0
    with Renderer({"size": size, "fov": fov, "view_distance": 48}) as r:
        w = World(12, {"lighting": "noon"})
        base = _pose_on_ground(w, yaw=20.0, pitch=-10.0)
        a = r.render(w, base).astype(np.float64).mean(axis=2)
        b = r.render(w, Pose(base.x, base.y, base.z, base.yaw + d, base.pitch)).astype(np.float64).mean(axis=2)
    expected = d / fov * size  # ~8.2 px; exact centre shift is f * tan(d)
    rows = slice(size // 2, size)  # terrain half; cropped columns avoid the edges
    errs = {s: np.abs(a[rows, 20 : size - 20] - b[rows, 20 + s : size - 20 + s]).mean() for s in range(-15, 16)}
    best = min(errs, key=errs.get)
    assert best > 0, f"content moved the wrong way: {best}"
    assert abs(best - expected) <= 2.0, (best, expected)


def test_camera_moved_along_x_sees_landmark_at_projected_pixel() -> None:
    """Find a log block with a clear line of sight along -x, look at it from two points along +x, and check
    that the pixel it projects to shows it at the right depth."""
    size, fov = 96, 70.0
    w = World(2, {"lighting": "noon"})
    vox, (x0, y0, _) = w.voxels(-64, -64, 64, 64)
    logs = np.argwhere(np.isin(vox, [7, 9, 11]))

    def clear(i: int, j: int, k: int) -> bool:  # air from 0.5 to 10.5 blocks in front of the trunk's -x face
        return i >= 11 and all(vox[i - t, j, k] == 0 for t in range(1, 12))

    i, j, k = next((i, j, k) for i, j, k in logs if clear(i, j, k))
    target = np.array([x0 + i, y0 + j + 0.5, k + 0.5])  # centre of the trunk block's -x face
    with Renderer({"size": size, "fov": fov}) as r:
        for back in (10.0, 7.0):
            pose = Pose(target[0] - back, target[1], target[2], 0.0, 0.0)
            img, depth = r.render(w, pose, depth=True)
            (col, row), front = project(pose, target[None], size, fov)[0][0], True
            assert front and abs(col - size / 2) < 1e-6 and abs(row - size / 2) < 1e-6
            # The four pixels around the image centre all lie on the face, at distance `back`.
            d = depth[size // 2 - 1:size // 2 + 1, size // 2 - 1:size // 2 + 1]
            assert np.allclose(d, back, atol=0.02), d
            assert w.block_at(target[0] + 0.5, target[1], target[2]) in (7, 9, 11)


def test_fog_blends_distant_terrain_into_sky(renderer: Renderer) -> None:
    w = World(3, {"lighting": "noon"})
    pose = _pose_on_ground(w, pitch=0.0)
    img, depth = renderer.render(w, pose, depth=True)
    far = (depth > 0.97 * renderer.config.view_distance)
    if far.any():
        hor = np.array(w.lighting.horizon) * 255
        assert np.abs(img[far].astype(float) - hor).max() < 60


def test_underwater_view_is_blue_and_short(renderer: Renderer) -> None:
    w = World(0)
    cols = w.columns(-300, -300, 300, 300)
    deep = np.argwhere(cols.height < w.config.sea_level - 6)
    i, j = deep[len(deep) // 2]
    x, y = -300 + i + 0.5, -300 + j + 0.5
    z = w.config.sea_level - 2.0
    assert w.is_water(x, y, z)
    under = renderer.render(w, Pose(x, y, z, 0.0, 0.0)).astype(float)
    above = renderer.render(w, Pose(x, y, w.config.sea_level + 3.0, 0.0, 0.0)).astype(float)
    assert under[..., 2].mean() > under[..., 0].mean() + 30
    assert under.std() < above.std()


@pytest.mark.parametrize("bad", [{"fov": 0}, {"fov": -5.0}, {"size": 0}, {"size": -2}, {"fov": float("nan")},
                                 {"sizee": 64}, {"msaa": 3}])
def test_bad_render_config_fails_at_construction(bad: dict) -> None:
    with pytest.raises(ConfigError):
        Renderer(bad)


@pytest.mark.parametrize("bad", [(0, 0, float("nan"), 0, 0), (0, 0, 50, float("inf"), 0), (0, 0, 50, 0, 120)])
def test_nan_or_bad_pose_fails_clearly(bad: tuple) -> None:
    with pytest.raises(ValueError, match="pose"):
        Pose(*bad)
    with pytest.raises(ValueError, match="pose"):
        Pose.from_array(bad)


@pytest.mark.slow  # many worlds rendered: seconds
def test_renderer_reused_over_many_worlds_does_not_leak() -> None:
    proc = psutil.Process(os.getpid())
    with Renderer({"size": 32, "view_distance": 24}) as r:
        def run(seeds: range) -> None:
            for s in seeds:
                w = World(s)
                for k in range(3):
                    r.render(w, _pose_on_ground(w, yaw=120.0 * k))
        run(range(1000, 1010))
        gc.collect()
        base = proc.memory_info().rss
        run(range(1010, 1070))
        gc.collect()
        grown = proc.memory_info().rss - base
        assert len(r._chunks.records) <= (2 * (math.ceil(24 / 32) + 3) + 1) ** 2
    assert grown < 40 * 2**20, f"RSS grew {grown / 2**20:.1f} MiB over 60 worlds"


def test_projection_convention() -> None:
    p = Pose(0, 0, 0, 90.0, 0.0)  # looking along +y
    pts, front = project(p, np.array([[0.0, 10.0, 0.0], [1.0, 10.0, 0.0], [0.0, 10.0, 1.0]]), 100, 70.0)
    assert front.all()
    assert np.allclose(pts[0], [50, 50])
    assert pts[1, 0] > 50  # looking along +y (north), +x (east) is on the right: x, y, z right-handed
    assert pts[2, 1] < 50  # up is toward row 0
    f = 50 / math.tan(math.radians(35))
    assert np.isclose(pts[1, 0] - 50, f / 10)


def test_msaa_renders_the_same_scene_with_smoother_edges() -> None:
    from worldgen.demo import spawn_pose

    w = World(2)
    pose = spawn_pose(w, yaw=30.0, pitch=-5.0)
    with Renderer({"size": 48, "view_distance": 24}) as r0, Renderer({"size": 48, "view_distance": 24, "msaa": 4}) as r4:
        a, da = r0.render(w, pose, depth=True)
        b, db = r4.render(w, pose, depth=True)
    diff = np.abs(a.astype(int) - b.astype(int))
    assert a.shape == b.shape == (48, 48, 3)
    assert diff.mean() < 6.0          # the same picture...
    assert (diff.sum(-1) > 0).any()   # ...with resolved (blended) edge pixels
    assert np.mean(np.abs(da - db) < 0.5) > 0.9


def test_underwater_look_and_flag_follow_the_drawn_water_surface(renderer) -> None:  # noqa: ANN001
    """An eye 2 cm above the drawn surface (0.875 up its water block) sees air; 2 cm below, the underwater tint."""
    import math

    from worldgen import World
    from worldgen import blocks as B
    from worldgen.pose import Pose

    for seed in range(40):
        w = World(seed)
        found = None
        for x in range(-60, 61, 3):
            for y in range(-60, 61, 3):
                col = w.column(x + 0.5, y + 0.5)
                tops = [k for k in range(len(col) - 1) if B.LIQUID[col[k]] and col[k + 1] == B.AIR]
                if tops:
                    found = (x + 0.5, y + 0.5, tops[-1])
                    break
            if found:
                break
        if found:
            break
    assert found, "no open water found in 40 worlds"
    x, y, k = found
    surface = k + B.WATER_SURFACE
    above, below = Pose(x, y, surface + 0.02, 0.0, -10.0), Pose(x, y, surface - 0.02, 0.0, -10.0)
    assert w.is_water(x, y, above.z) and not w.below_water_surface(x, y, above.z)
    assert w.below_water_surface(x, y, below.z)
    assert math.floor(above.z) == math.floor(below.z) == k  # both eyes inside the same water block
    img_above, img_below = renderer.render(w, above), renderer.render(w, below)
    # the tint and the short underwater fog: the view below is far bluer than red, the one above is not fogged
    def blue_excess(img):  # noqa: ANN001, ANN202
        return float(img[..., 2].astype(float).mean() - img[..., 0].astype(float).mean())
    assert blue_excess(img_below) > blue_excess(img_above) + 20
