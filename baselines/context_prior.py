"""``context_prior``: probability mass spread around the context poses, ignoring the target image.

This is the pose prior the paper says the discriminative model learns: the target was recorded on the same
walk, so it is likely near some context pose. Each context pose gets equal weight; kernels are Gaussian in
x, y (``sigma_xy``, normalized units), z and pitch, von Mises in yaw (``kappa_yaw``), plus a ``floor`` of
uniform mass so no cell has probability zero.
"""

from __future__ import annotations

import numpy as np

from benchmark.api import DiscriminativeLocalizer
from benchmark.belief import PoseBelief
from benchmark.episodes import EpisodeBatch

from .maps import mixture_belief


class ContextPrior(DiscriminativeLocalizer):
    name = "context_prior"
    default_config = {"sigma_xy": 0.08, "sigma_z": 0.05, "kappa_yaw": 2.0, "sigma_pitch": 8.0, "floor": 0.01}
    positive_config = ("sigma_xy", "sigma_z", "kappa_yaw", "sigma_pitch")

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        c = self.config
        logw = np.zeros(batch.context_poses.shape[:2])
        return mixture_belief(batch.context_poses, logw, c["sigma_xy"], c["sigma_z"], c["kappa_yaw"],
                              c["sigma_pitch"], c["floor"])
