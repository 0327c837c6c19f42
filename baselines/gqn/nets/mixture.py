"""The attention-mixture maps of ``disc_att`` with ``att_mixture`` (docs/models.md, "matching"): each context
image's pose spreads a kernel on the benchmark's grids (Gaussian in x, y, z and pitch, von Mises in yaw, each
normalized on its grid), the kernels are mixed with the attention each image received (the layers'
attention mixed by learned weights), and each map is the mixture of this kernel map and the network's own
map, with a learned weight.

Why: with the appendix's heads, the loss reaches the attention only through several random layers, and the
attention drifts to what helps the easy maps (z) first. Here the true pose's likelihood depends on the attention
directly, so its gradient raises the weight of the context images whose pose explains the target, which is
matching. The kernel widths are learned (log scale), starting at ``nearest_image``'s defaults.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from benchmark.grids import PITCH, YAW, X, Y, Z

from .layers import full_precision, wide

INIT = {"sigma_xy": 0.06, "sigma_z": 0.05, "kappa_yaw": 8.0, "sigma_pitch": 6.0}
LR_GAIN = 10.0  # the mixture's few scalars (log widths, weights) learn at this multiple of the run's lr


def param_groups(net: nn.Module, lr: float) -> list[dict]:
    """Adam's parameter groups: the mixture's scalars at ``LR_GAIN * lr``, everything else at ``lr``."""
    fast = {id(p) for m in net.modules() if isinstance(m, MixtureMaps) for p in m.parameters()}
    rest = [p for p in net.parameters() if id(p) not in fast]
    groups = [{"params": rest, "lr": lr}]
    if fast:
        groups.append({"params": [p for p in net.parameters() if id(p) in fast], "lr": lr * LR_GAIN})
    return groups


def _grid(g: object) -> torch.Tensor:
    return torch.from_numpy(np.asarray(g.centres)).float()  # type: ignore[attr-defined]


class MixtureMaps(nn.Module):
    def __init__(self, layers: int) -> None:
        super().__init__()
        self.layer_logit = nn.Parameter(torch.zeros(layers))  # which layers' attention weighs the images (learned)
        self.log_width = nn.ParameterDict({k: nn.Parameter(torch.tensor(math.log(v))) for k, v in INIT.items()})
        self.mix_logit = nn.Parameter(torch.zeros(4))  # per map (xy, z, yaw, pitch): the kernel map's weight
        for name, g in (("cx", X), ("cy", Y), ("cz", Z), ("cyaw", YAW), ("cpitch", PITCH)):
            self.register_buffer(name, _grid(g), persistent=False)

    def kernels(self, poses7: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per context image, the log kernel on each grid: xy as its x and y factors (B, k, 100) each, z (B, k, 100),
        yaw (B, k, 360), pitch (B, k, 50); each sums to one over its grid."""
        p = wide(poses7)
        w = {k: v.exp() for k, v in self.log_width.items()}

        def gauss(c: torch.Tensor, v: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
            return torch.log_softmax(-0.5 * ((c - v[..., None]) / s) ** 2, -1)

        yaw = torch.atan2(p[..., 3], p[..., 4])
        pitch = torch.rad2deg(torch.atan2(p[..., 5], p[..., 6]))
        kx, ky = gauss(self.cx, p[..., 0], w["sigma_xy"]), gauss(self.cy, p[..., 1], w["sigma_xy"])
        return {"xy": (kx, ky),
                "z": gauss(self.cz, p[..., 2], w["sigma_z"]),
                "yaw": torch.log_softmax(w["kappa_yaw"] * torch.cos(torch.deg2rad(self.cyaw) - yaw[..., None]), -1),
                "pitch": gauss(self.cpitch, pitch, w["sigma_pitch"])}

    def forward(self, maps: dict[str, torch.Tensor], poses7: torch.Tensor,
                layer_weights: list[torch.Tensor]) -> dict[str, torch.Tensor]:
        """``maps`` (log-probabilities) mixed with the kernel maps of the context ``poses7`` (B, k, 7) weighted by
        the images' attention: per layer (B, k), each summing to one, mixed over the layers by learned weights."""
        with full_precision(poses7):  # under bf16 autocast the bmm below would round the maps off normalization
            return self._mix(maps, poses7, layer_weights)

    def _mix(self, maps: dict[str, torch.Tensor], poses7: torch.Tensor,
             layer_weights: list[torch.Tensor]) -> dict[str, torch.Tensor]:
        mix_l = torch.softmax(self.layer_logit, 0)
        image_weights = (torch.stack([wide(w) for w in layer_weights], 0) * mix_l[:, None, None]).sum(0)
        logw = torch.log(image_weights.clamp_min(1e-30))
        out = {}
        for i, (name, ker) in enumerate(self.kernels(poses7).items()):
            if name == "xy":  # sum_k w_k Kx_k (x) Ky_k as one product; tails far below 1e-30 count as 1e-30
                kx, ky = ker
                mix = torch.bmm((kx.exp() * image_weights[..., None]).transpose(1, 2), ky.exp())
                mix = torch.log(mix.clamp_min(1e-30))
            else:
                mix = torch.logsumexp(logw[..., None] + ker, 1)
            a = self.mix_logit[i]
            out[name] = torch.logaddexp(nn.functional.logsigmoid(a) + mix,
                                        nn.functional.logsigmoid(-a) + wide(maps[name]))
        return out
