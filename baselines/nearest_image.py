"""``nearest_image``: retrieval. The target takes the pose of the context images that look most like it.

Descriptor: the image box-averaged to 8 x 8 RGB (192 values), minus its mean, scaled to unit length; two
images' similarity is the dot product of their descriptors (cosine similarity, in [-1, 1]). Each context
pose gets the weight ``softmax(similarity / temperature)``, and the maps are the weighted mixture of the
same kernels as ``context_prior`` (so with a huge temperature it becomes ``context_prior``).
"""

from __future__ import annotations

import numpy as np

from benchmark.api import DiscriminativeLocalizer
from benchmark.belief import PoseBelief
from benchmark.episodes import EpisodeBatch

from .maps import mixture_belief


def descriptor(images: np.ndarray, cells: int = 8) -> np.ndarray:
    """(..., 3, S, S) float images -> (..., 3 * cells^2) zero-mean unit-norm descriptors."""
    s = images.shape[-1]
    f = s // cells
    x = images[..., : f * cells, : f * cells]
    x = x.reshape(*x.shape[:-2], cells, f, cells, f).mean(axis=(-3, -1)).reshape(*images.shape[:-3], -1)
    x = x - x.mean(axis=-1, keepdims=True)
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-8)


class NearestImage(DiscriminativeLocalizer):
    name = "nearest_image"
    default_config = {"temperature": 0.05, "sigma_xy": 0.06, "sigma_z": 0.05, "kappa_yaw": 8.0,
                      "sigma_pitch": 6.0, "floor": 0.01, "cells": 8}
    positive_config = ("temperature", "sigma_xy", "sigma_z", "kappa_yaw", "sigma_pitch", "cells")

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        c = self.config
        d_ctx = descriptor(batch.context_images, c["cells"])           # (B, k, D)
        d_tgt = descriptor(batch.target_images, c["cells"])            # (B, D)
        sim = np.einsum("bkd,bd->bk", d_ctx, d_tgt)
        logw = sim / c["temperature"]
        logw = logw - logw.max(1, keepdims=True)
        return mixture_belief(batch.context_poses, logw, c["sigma_xy"], c["sigma_z"], c["kappa_yaw"],
                              c["sigma_pitch"], c["floor"])
