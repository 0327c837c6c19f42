"""The representation network (appendix B): a 6-layer CNN per context image, the pose 7-vector broadcast and
concatenated after layer 3, outputs summed over the context into the 8 x 8 scene representation."""

from __future__ import annotations

import torch
from torch import nn

from ..presets import Sizes
from .layers import ConvStack, broadcast


def rep_specs(w: int) -> tuple[list[tuple[int, int, int]], list[tuple[int, int, int]]]:
    """Layers 1-3 and 4-6 as [k, s, c]: [2,2,w] [3,1,w] [2,2,2w] | pose | [3,1,w] [3,1,w] [3,1,2w]."""
    return [(2, 2, w), (3, 1, w), (2, 2, 2 * w)], [(3, 1, w), (3, 1, w), (3, 1, 2 * w)]


class Representation(nn.Module):
    def __init__(self, sizes: Sizes):
        super().__init__()
        first, second = rep_specs(sizes.width)
        self.pre = ConvStack(3, first)
        self.post = ConvStack(self.pre.out_channels + 7, second)
        self.channels = self.post.out_channels

    def per_image(self, images: torch.Tensor, poses7: torch.Tensor) -> torch.Tensor:
        """(N, 3, 32, 32), (N, 7) -> (N, 2w, 8, 8)."""
        f = self.pre(images)
        return self.post(torch.cat([f, broadcast(poses7.to(f.dtype), f.shape[2], f.shape[3])], 1))

    def forward(self, images: torch.Tensor, poses7: torch.Tensor) -> torch.Tensor:
        """Context (B, K, 3, 32, 32), (B, K, 7) -> scene representation (B, 2w, 8, 8), summed over K."""
        b, k = images.shape[:2]
        r = self.per_image(images.flatten(0, 1), poses7.flatten(0, 1))
        return r.unflatten(0, (b, k)).sum(1)
