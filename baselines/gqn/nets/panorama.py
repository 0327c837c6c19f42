"""The panorama of ``disc`` with ``rep_panorama`` (docs/models.md, "matching"): a summed scene representation
that a target can be matched against.

The appendix's representation sums one feature map per context image, so a target can only be compared with
the sum of all of them. The panorama sums per viewing direction instead: each context image is assigned
(softly, nearest bin first) to one of B yaw bins, and each bin holds the sums over the context of its images'
descriptors, their poses and their count. It stays a sum over the context (invariant to its order, of a size
that does not grow with k), as the appendix's representation is. The target's descriptor (same encoder,
same projection) is compared with each bin's mean descriptor by a centred cosine with a learned temperature
(the scene's mean descriptor removed, as in ``disc_att``'s matching reader), plus the log of the bin's count,
and the bins' softmax weighs the kernel maps around each bin's mean pose (:class:`MixtureMaps`), which are
mixed with the network's own maps.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..presets import Sizes
from .attention import MATCH_TEMPERATURE
from .layers import ConvStack, full_precision, wide
from .mixture import MixtureMaps

DESCRIPTOR = 128    # the projected descriptor's size
EMPTY = 1e-30       # a bin with less than this share of all images is empty
BIN_SHARPNESS = 3.0  # an image on a bin's centre weighs e^3 = 20x more there than in the next bin


def bin_centres(bins: int) -> torch.Tensor:
    """The B yaw bins' centres in radians, (i + 0.5) * 2 pi / B."""
    return (torch.arange(bins, dtype=torch.float32) + 0.5) * (2 * math.pi / bins)


def bin_sharpness(bins: int) -> float:
    """The soft assignment's sharpness: an image on a bin's centre weighs e^BIN_SHARPNESS more there than in the
    next bin."""
    return BIN_SHARPNESS / (1 - math.cos(2 * math.pi / bins))


def yaw_of(poses7: torch.Tensor) -> torch.Tensor:
    """The yaw in radians of pose 7-vectors (..., 7) (fp32)."""
    p = wide(poses7)
    return torch.atan2(p[..., 3], p[..., 4])


def assign_bins(poses7: torch.Tensor, centres: torch.Tensor, sharpness: float) -> torch.Tensor:
    """Each image's share of each yaw bin (..., B), summing to one over the bins."""
    return torch.softmax(sharpness * torch.cos(yaw_of(poses7)[..., None] - centres), -1)


def encoder_spec(w: int) -> list[tuple[int, int, int]]:
    """The localization network's query CNN layers 1-5 (32 x 32 -> 8 x 8 x 2w)."""
    return [(3, 2, w), (3, 2, 2 * w), (3, 1, 2 * w), (1, 1, 2 * w), (1, 1, 2 * w)]


class Panorama(nn.Module):
    def __init__(self, sizes: Sizes):
        super().__init__()
        self.bins = sizes.rep_panorama
        self.encoder = ConvStack(3, encoder_spec(sizes.width))
        self.project = nn.Linear(self.encoder.out_channels * 64, DESCRIPTOR)
        self.log_temperature = nn.Parameter(torch.tensor(math.log(MATCH_TEMPERATURE)))
        self.mixture = MixtureMaps(1)
        self.register_buffer("centres", bin_centres(self.bins), persistent=False)
        self.sharpness = bin_sharpness(self.bins)

    def describe(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 3, 32, 32) -> descriptors (N, DESCRIPTOR), fp32."""
        return wide(self.project(self.encoder(images).flatten(1)))

    def represent(self, images: torch.Tensor, poses7: torch.Tensor) -> dict[str, torch.Tensor]:
        """Context (B, K, 3, S, S), (B, K, 7) -> per bin the sums over the context: ``count`` (B, Bn),
        ``descriptor`` (B, Bn, D) and ``pose`` (B, Bn, 7); and ``share``, each image's share of each bin (B, K, Bn)."""
        b, k = images.shape[:2]
        d = self.describe(images.flatten(0, 1)).unflatten(0, (b, k))
        a = self.assign(poses7)
        at = a.transpose(1, 2)
        with full_precision(d):  # the sums in fp32 under bf16 autocast too
            return {"count": at.sum(2), "descriptor": torch.bmm(at, d), "pose": torch.bmm(at, wide(poses7)),
                    "share": a}

    def assign(self, poses7: torch.Tensor) -> torch.Tensor:
        """Each context image's share of each bin (B, K, Bn), summing to one over the bins."""
        return assign_bins(poses7, self.centres, self.sharpness)

    def bin_weights(self, target: torch.Tensor, r: dict[str, torch.Tensor]) -> torch.Tensor:
        """The bins' softmax weights (B, Bn) for targets (B, 3, S, S)."""
        q = self.describe(target)
        n = r["count"]
        mean = r["descriptor"].sum(1) / n.sum(1, keepdim=True)                 # the scene's mean descriptor
        with full_precision(q):
            m = r["descriptor"] / n.clamp_min(EMPTY)[..., None]
            cos = (F.normalize(m - mean[:, None], dim=-1) * F.normalize(q - mean, dim=-1)[:, None]).sum(-1)
            # + log(count): a bin holding a share of an image weighs that share of the image (a bin that holds a
            # small share of one image has that image's descriptor), so the weights are each image's, spread
            # over the bins its share fell in; empty bins (no mean descriptor) weigh nothing
            logits = cos * self.log_temperature.exp() + torch.log(n.clamp_min(EMPTY))
            return torch.softmax(logits.masked_fill(n < EMPTY, -math.inf), -1)

    def forward(self, maps: dict[str, torch.Tensor], target: torch.Tensor, images: torch.Tensor,
                poses7: torch.Tensor, record: list[torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
        """``maps`` mixed with the kernel maps around the bins' mean poses, weighted by the target's match with
        each bin; ``record`` (when given) receives each context image's weight (B, K): its share of each bin's
        count times that bin's weight, summed over the bins."""
        r = self.represent(images, poses7)
        w = self.bin_weights(target, r)
        pose = r["pose"] / r["count"].clamp_min(EMPTY)[..., None]
        if record is not None:
            per_count = w / r["count"].clamp_min(EMPTY)
            record.append((r["share"] * per_count[:, None]).sum(-1).detach())
        return self.mixture(maps, pose, [w])
