"""Render a picture, or the contact sheet in docs/, from the command line.

    python -m worldgen.demo --seed 3 --out frame.png          # one frame from the world's spawn point
    python -m worldgen.demo --sheet docs/img/contact_sheet.png  # every biome and lighting condition
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from . import PRESETS, Pose, Renderer, World
from .pose import wrap_yaw
from .terrain import BIOME_NAMES


def spawn_pose(world: World, x: float = 0.5, y: float = 0.5, yaw: float = 0.0, pitch: float = 0.0) -> Pose:
    """Eye pose standing on the ground (or floating on the water) at (x, y)."""
    return world.eye_pose(x, y, yaw, pitch)


def find_biome(world: World, biome: str, radius: int = 600, step: int = 24) -> tuple[float, float] | None:
    """A column of ``biome`` near the origin whose surroundings share it (spiral search on a grid)."""
    b = BIOME_NAMES.index(biome)
    cols = world.columns(-radius, -radius, radius, radius)
    ok = cols.biome == b
    ii, jj = np.nonzero(ok[::step, ::step])
    if ii.size == 0:
        return None
    xs, ys = ii * step - radius + 0.5, jj * step - radius + 0.5
    k = int(np.argmin(xs**2 + ys**2))
    return float(xs[k]), float(ys[k])


def _open_view(r: Renderer, w: World, pos: tuple[float, float], pitch: float, start: float) -> np.ndarray:
    """Of eight headings, the view whose nearest tenth of the pixels is farthest (not a wall of leaves)."""
    best, best_d = None, -1.0
    for k in range(8):
        img, depth = r.render(w, spawn_pose(w, *pos, yaw=wrap_yaw(start + 45.0 * k), pitch=pitch),
                              depth=True)
        d = np.where(depth > 0, depth, 1e3)
        near = float(np.percentile(d, 10))
        if near > best_d:
            best, best_d = img, near
    return best


def contact_sheet(out: Path, size: int = 128, seeds: int = 3) -> Path:
    """One row per biome, one column per lighting preset (plus extra seeds), each tile labelled."""
    lights = sorted(PRESETS)
    tiles = []
    labels = []
    with Renderer({"size": size}) as r:
        for biome in ("plains", "forest", "desert", "snowy_mountains", "ocean", "beach"):
            row = []
            for k, light in enumerate(lights):
                for seed in range(k * 7 + 1, k * 7 + 1 + 40):
                    w = World(seed, {"lighting": light})
                    pos = find_biome(w, biome)
                    if pos is not None:
                        break
                if pos is None:
                    row.append(np.zeros((size, size, 3), np.uint8))
                    continue
                pitch = -8.0 if biome in ("ocean", "beach") else 0.0
                row.append(_open_view(r, w, pos, pitch, start=wrap_yaw(seed * 47.0 + 180.0)))
                labels.append((len(tiles), len(row) - 1, f"{biome} / {light} / seed {seed}"))
            tiles.append(row)
        row = []
        for seed in range(seeds + 1):
            w = World(100 + seed)
            row.append(r.render(w, spawn_pose(w, yaw=seed * 90.0 - 180.0)))
        tiles.append(row)
    ncols = max(len(t) for t in tiles)
    sheet = np.full((len(tiles) * (size + 14), ncols * size, 3), 255, np.uint8)
    for i, row in enumerate(tiles):
        for j, t in enumerate(row):
            sheet[i * (size + 14) + 14 : i * (size + 14) + 14 + size, j * size : (j + 1) * size] = t
    img = Image.fromarray(sheet)
    d = ImageDraw.Draw(img)
    for i, j, text in labels:
        d.text((j * size + 2, i * (size + 14) + 1), text, fill=(0, 0, 0))
    d.text((2, len(tiles[:-1]) * (size + 14) + 1), "seeds 100-103 at their origin, lighting auto", fill=(0, 0, 0))
    out.parent.mkdir(parents=True, exist_ok=True)
    img.save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--yaw", type=float, default=0.0)
    ap.add_argument("--pitch", type=float, default=0.0)
    ap.add_argument("--out", type=Path, default=Path("frame.png"))
    ap.add_argument("--sheet", type=Path, default=None, help="write the contact sheet here instead")
    a = ap.parse_args(argv)
    try:
        if a.sheet is not None:
            print(contact_sheet(a.sheet))
            return 0
        w = World(a.seed)
        with Renderer({"size": a.size}) as r:
            img = r.render(w, spawn_pose(w, yaw=a.yaw, pitch=a.pitch))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    Image.fromarray(img).save(a.out)
    print(f"{a.out} (seed {a.seed}, {w.lighting.name}, {w.biome_at(0.5, 0.5)}, {math.floor(w.ground_height(0.5, 0.5))} high)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
