"""BrightnessMatch: the target is near the context images whose mean brightness is closest to its own."""

from __future__ import annotations

import numpy as np

from benchmark import DiscriminativeLocalizer, EpisodeBatch, PoseBelief
from benchmark.grids import YAW, X, Y


class BrightnessMatch(DiscriminativeLocalizer):
    name = "brightness_match"
    default_config = {"sigma_xy": 0.1, "temperature": 0.02, "kappa_yaw": 4.0}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        c = self.config
        ctx = batch.context_images.mean(axis=(2, 3, 4))             # (B, k) mean brightness per context image
        tgt = batch.target_images.mean(axis=(1, 2, 3))              # (B,)
        w = -np.abs(ctx - tgt[:, None]) / c["temperature"]          # log-weights of the context poses
        w = w - np.log(np.exp(w - w.max(1, keepdims=True)).sum(1, keepdims=True)) - w.max(1, keepdims=True)
        p = batch.context_poses
        dx = X.centres[None, None, :, None] - p[:, :, 0, None, None]
        dy = Y.centres[None, None, None, :] - p[:, :, 1, None, None]
        xy = np.log(np.einsum("bk,bkij->bij", np.exp(w), np.exp(-(dx**2 + dy**2) / (2 * c["sigma_xy"] ** 2))) + 1e-12)
        yaw = np.log(np.einsum("bk,bkj->bj", np.exp(w),
                               np.exp(c["kappa_yaw"] * np.cos(np.radians(YAW.centres - p[:, :, 3, None])))) + 1e-12)
        return PoseBelief.from_logits(xy=xy, yaw=yaw)   # normalizes each map; z and pitch are not estimated
