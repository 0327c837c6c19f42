"""``nearest_view``: a non-learned generative localizer, the simplest model of p(image | pose, context).

It predicts the image at a candidate pose as the context image whose pose is nearest (distance in x, y, z
plus ``yaw_weight`` times the wrapped yaw difference in radians, plus the pitch difference likewise), and
scores the target with an isotropic Gaussian on pixels, log p = -||target - prediction||^2 / (2 sigma^2),
less ``d / distance_scale`` for the pose distance d to that context pose (a prediction copied from far away
is less trustworthy), up to a constant. ``sigma`` is deliberately broad (pixel values are in [0, 1] and a
32 x 32 x 3 image has 3072 of them) so the maps are not degenerate.
It exercises the harness's grid search the way a GQN would, at a tiny cost.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmark.api import GenerativeLocalizer
from benchmark.episodes import EpisodeBatch
from benchmark.grids import wrap_degrees


class NearestView(GenerativeLocalizer):
    name = "nearest_view"
    default_config = {"sigma": 3.0, "yaw_weight": 0.5, "pitch_weight": 0.2, "distance_scale": 0.05}
    positive_config = ("sigma", "distance_scale")

    def encode(self, batch: EpisodeBatch) -> Any:
        # Per episode and context image: squared pixel distance to the target (the only image terms needed).
        diff = batch.context_images - batch.target_images[:, None]
        return {"sq": np.einsum("bkchw,bkchw->bk", diff, diff), "poses": batch.context_poses}

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        c = self.config
        ctx = state["poses"]                                              # (B, k, 5)
        d = np.sum((poses[:, :, None, :3] - ctx[:, None, :, :3]) ** 2, axis=-1)
        dyaw = np.radians(wrap_degrees(poses[:, :, None, 3] - ctx[:, None, :, 3]))
        dp = np.radians(poses[:, :, None, 4] - ctx[:, None, :, 4])
        d = d + (c["yaw_weight"] * dyaw) ** 2 + (c["pitch_weight"] * dp) ** 2
        nearest = np.argmin(d, axis=2)                                    # (B, M)
        sq = np.take_along_axis(state["sq"], nearest, axis=1)
        dist = np.sqrt(np.take_along_axis(d, nearest[..., None], axis=2)[..., 0])
        return -sq / (2.0 * c["sigma"] ** 2) - dist / c["distance_scale"]
