"""The representation network (appendix B): a 6-layer CNN per context image, the pose 7-vector broadcast and
concatenated after layer 3, outputs summed over the context into the 8 x 8 scene representation.

With ``gen_panorama`` = B (docs/models.md, "matching") the same per-image outputs are also summed per yaw bin
(each image softly in the bins nearest its yaw, as ``disc``'s panorama assigns them): the bins' mean
representations and log counts, still sums over the context, from which the generator takes the representation
seen toward each query's yaw."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..presets import Sizes
from .layers import ConvStack, broadcast, full_precision, wide
from .panorama import EMPTY, assign_bins, bin_centres, bin_sharpness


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
        self.bins = sizes.gen_panorama
        if self.bins:
            self.register_buffer("centres", bin_centres(self.bins), persistent=False)
            self.sharpness = bin_sharpness(self.bins)

    def per_image(self, images: torch.Tensor, poses7: torch.Tensor) -> torch.Tensor:
        """(N, 3, 32, 32), (N, 7) -> (N, 2w, 8, 8)."""
        f = self.pre(images)
        return self.post(torch.cat([f, broadcast(poses7.to(f.dtype), f.shape[2], f.shape[3])], 1))

    def forward(self, images: torch.Tensor, poses7: torch.Tensor
                ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor] | None]:
        """Context (B, K, 3, 32, 32), (B, K, 7) -> scene representation (B, 2w, 8, 8), summed over K; with bins,
        also the bins' mean representations and pixels (B, Bn, 2w + 48, 8, 8) (zero where empty) and log counts (B, Bn) (-inf
        where empty), else None."""
        b, k = images.shape[:2]
        r = self.per_image(images.flatten(0, 1), poses7.flatten(0, 1)).unflatten(0, (b, k))
        if not self.bins:
            return r.sum(1), None
        rep = r.sum(1)
        # each image's representation and its pixels at 8 x 8 (4 x 4 blocks as channels, as the inference reads
        # the target): the generator can then copy what was seen toward a yaw without decoding it first
        pix = F.pixel_unshuffle(images.flatten(0, 1), images.shape[-1] // r.shape[-1]).unflatten(0, (b, k))
        r = torch.cat([r, pix.to(r.dtype)], 2)
        share = assign_bins(poses7, self.centres, self.sharpness).transpose(1, 2)   # (B, Bn, K)
        count = share.sum(2)
        with full_precision(r):  # the sums in fp32 under bf16 autocast too
            sums = torch.bmm(share, wide(r).flatten(2)).unflatten(2, r.shape[2:])      # (B, Bn, 2w + 48, 8, 8)
        mean = (sums / count.clamp_min(EMPTY)[..., None, None, None]).to(r.dtype)
        log_count = torch.log(count.clamp_min(EMPTY)).masked_fill(count < EMPTY, float("-inf"))
        return rep, (mean, log_count)
