"""Install check: render one real frame off-screen and verify it, printing the GL platform used.

Run as ``python -m worldgen.glcheck``; exits non-zero if no off-screen renderer works.
"""

from __future__ import annotations

import sys

import numpy as np

from . import Renderer, World


def main() -> int:
    world = World(0, {"lighting": "noon"})
    with Renderer({"size": 32, "view_distance": 24}) as r:
        img = r.render(world, world.eye_pose(0.5, 0.5, 0.0, 10.0))
        platform = r.platform
    ok = img.shape == (32, 32, 3) and img.dtype == np.uint8 and img.std() > 1.0
    print(f"worldgen renderer: platform={platform} frame={img.shape} mean={img.mean():.1f} {'OK' if ok else 'FAILED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
