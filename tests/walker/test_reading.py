"""The PyTorch dataset and the preview figure, on the session's tiny real dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image

from walker.labels import EPISODE_POSITION_SCALE, episode_frame, to_model_vector
from walker.preview import preview, top_down_map
from walker.reader import WalkDataset
from walker.torch_data import ContextTargetDataset, downscale
from worldgen.pose import Pose


def test_examples_have_the_papers_shapes_and_distinct_frames(tiny_dataset: Path) -> None:
    ds = ContextTargetDataset(tiny_dataset, split="train", k=5, image_size=16, seed=3)
    assert len(ds) == 3
    ex = ds[1]
    assert ex["context_images"].shape == (5, 3, 16, 16) and ex["context_images"].dtype == torch.float32
    assert ex["target_image"].shape == (3, 16, 16)
    assert ex["context_poses"].shape == (5, 7) and ex["target_pose"].shape == (7,)
    assert 0.0 <= float(ex["context_images"].min()) and float(ex["context_images"].max()) <= 1.0
    idx = ds.frames_for(1)
    assert len(set(idx.tolist())) == 6  # k context frames and a target, all different
    sc = WalkDataset(tiny_dataset).scene("train", 1)
    framed = episode_frame(sc.poses_raw[idx], 5, EPISODE_POSITION_SCALE)  # the benchmark's episode frame
    assert torch.allclose(ex["target_pose"], torch.from_numpy(to_model_vector(framed[-1]).astype(np.float32)))
    assert torch.allclose(ex["target_image"], downscale(sc.images[idx[-1]][None], 16)[0])


def test_downscale_is_a_box_average() -> None:
    img = np.zeros((1, 4, 4, 3), np.uint8)
    img[0, :2, :2] = 255
    out = downscale(img, 2)
    assert out.shape == (1, 3, 2, 2)
    assert torch.allclose(out[0, :, 0, 0], torch.ones(3)) and float(out[0, :, 1, 1].sum()) == 0.0


def test_deterministic_and_independent_of_loader_workers(tiny_dataset: Path) -> None:
    ds = ContextTargetDataset(tiny_dataset, k=4, seed=0)
    a = [b["target_image"] for b in torch.utils.data.DataLoader(ds, batch_size=2, num_workers=0)]
    b = [b["target_image"] for b in torch.utils.data.DataLoader(ds, batch_size=2, num_workers=2)]
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    before = ds.frames_for(0)
    ds.set_epoch(1)
    assert not np.array_equal(before, ds.frames_for(0))


def test_preview_png_and_map_orientation(tiny_dataset: Path, tmp_path: Path) -> None:
    out = preview(tiny_dataset, tmp_path / "p.png", split="test", scene=0, frames=6)
    im = Image.open(out)
    assert im.size[0] > 600 and im.size[1] > 300
    world = WalkDataset(tiny_dataset).world("test", 0)
    m = top_down_map(world, -8, -8, 8, 8)
    assert m.shape == (16, 16, 3)
    vox, _ = world.voxels(-8, -8, 8, 8)
    top_is_water = np.array([[vox[i, j][vox[i, j] != 0][-1] == 5 for j in range(16)] for i in range(16)])
    if top_is_water.any():  # water columns are drawn blue
        assert np.all(m[top_is_water][:, 2] > m[top_is_water][:, 0])


def test_gqn_export_round_trip(tiny_dataset: Path, tmp_path: Path) -> None:
    import gzip
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "walker.cli", "export-gqn", "--data", str(tiny_dataset), "--out",
                        str(tmp_path / "gqn"), "--size", "16", "--batch", "2"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "gqn" / "train").iterdir()) == ["0.pt.gz", "1.pt.gz"]
    with gzip.open(tmp_path / "gqn" / "train" / "1.pt.gz") as f:
        items = torch.load(f, weights_only=True)  # as a PyTorch >= 2.6 reader does by default
    frames, cams = (t.numpy() for t in items[0])
    assert len(items) == 1 and frames.shape == (12, 16, 16, 3) and frames.dtype == np.uint8
    sc = WalkDataset(tiny_dataset).scene("train", 2)
    assert np.allclose(cams[:, :3], sc.poses[:, :3]) and np.allclose(cams[:, 3], np.radians(sc.poses[:, 3]), atol=1e-6)
    assert np.abs(frames.astype(int) - downscale(sc.images, 16).numpy().transpose(0, 2, 3, 1) * 255).max() <= 1
    r = subprocess.run([sys.executable, "-m", "walker.cli", "export-gqn", "--data", str(tiny_dataset), "--out",
                        str(tmp_path / "x"), "--size", "5"], capture_output=True, text=True)
    assert r.returncode == 2 and "must divide" in r.stderr


def test_a_frame_reprojects_with_the_stored_camera_alone(tiny_dataset: Path) -> None:
    """With only the shard's attributes (camera intrinsics, pose convention) and the stored pose, every pixel's
    rendered depth back-projects onto a block face (a whole-number plane, or the water surface at 0.875), and
    a block's corner projects to where that block is seen."""
    import json
    import math

    import h5py

    from worldgen import Renderer

    shard = sorted(tiny_dataset.glob("train-*.h5"))[0]
    with h5py.File(shard, "r") as h:
        cam = json.loads(h.attrs["camera"])
        pose = h["poses_raw"][0, 5]
    man = json.loads((tiny_dataset / "manifest.json").read_text())
    assert man["camera"] == cam and cam["image_size"] == [32, 32]
    f, (cx, cy) = cam["focal_px"], cam["principal_point_px"]
    yw, pt = math.radians(pose[3]), math.radians(pose[4])
    fwd = np.array([math.cos(pt) * math.cos(yw), math.cos(pt) * math.sin(yw), math.sin(pt)])
    right = np.array([math.sin(yw), -math.cos(yw), 0.0])
    up = np.cross(right, fwd)
    eye = pose[:3]

    def project(p: np.ndarray) -> np.ndarray:
        d = p - eye
        return np.array([cx + f * d @ right / (d @ fwd), cy - f * d @ up / (d @ fwd)])

    ds = WalkDataset(tiny_dataset)
    with Renderer(ds.config.render) as r:
        _, depth = r.render(ds.world("train", 0), Pose.from_array(pose), depth=True)
    on_face, n = 0, 0
    for row in range(0, 32, 2):
        for col in range(0, 32, 2):
            z = float(depth[row, col])
            if z <= 0:
                continue
            u, v = (col + 0.5 - cx) / f, (cy - row - 0.5) / f
            p = eye + z * (fwd + u * right + v * up)  # depth is the distance along the view axis
            n += 1
            frac = np.abs(p - np.round(p))
            on_face += bool((frac < 0.03).any() or abs(p[2] - math.floor(p[2]) - 0.875) < 0.03)
    assert n > 50 and on_face / n > 0.95, (on_face, n)
    # A corner of the block seen at the centre pixel projects near that pixel (within the block's extent).
    z = float(depth[16, 16])
    p = eye + z * (fwd + (16.5 - cx) / f * right + (cy - 16.5) / f * up)
    block = np.floor(p - 0.01 * fwd)  # the block the ray entered
    corners = np.array([block + [i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    px = np.array([project(c) for c in corners])
    assert px[:, 0].min() <= 16.5 <= px[:, 0].max() and px[:, 1].min() <= 16.5 <= px[:, 1].max()
