"""Patch attention (appendix B, "Attention GQN"): a dictionary of every 8 x 8 x 3 patch of every context image
(overlap 4), each with its own image's pose 7-vector, its 2D patch coordinates and its key from the key CNN;
a query from a recurrent state reads it by dot-product softmax.

A scene's dictionary holds only that scene's patches: attention never crosses the episodes of a batch.
Patches are taken from the image padded by 2 pixels, so that the 8 x 8 patches at stride 4 are centred on
the 4 x 4 cells of the key CNN's 8 x 8 map, one patch per key.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..presets import Sizes
from .layers import ConvStack, wide

PATCH, STRIDE = 8, 4


def key_spec(w: int) -> list[tuple[int, int, int]]:
    """[2,2,w] [3,1,w] [2,2,2w] [1,1,w] [1,1,w] [1,1,2w]: each output pixel covers a 4 x 4 image cell."""
    return [(2, 2, w), (3, 1, w), (2, 2, 2 * w), (1, 1, w), (1, 1, w), (1, 1, 2 * w)]


@dataclass
class Dictionary:
    """Per scene: ``keys`` (B, N, Dk) and ``values`` (B, N, Dv): patch, pose 7-vector, patch coordinates, key."""

    keys: torch.Tensor
    values: torch.Tensor


class PatchDictionary(nn.Module):
    def __init__(self, sizes: Sizes, image_size: int = 32):
        super().__init__()
        self.key_net = ConvStack(3, key_spec(sizes.width), last_relu=False)
        self.key_dim = self.key_net.out_channels
        self.grid = image_size // STRIDE
        self.value_dim = 3 * PATCH * PATCH + 7 + 2 + self.key_dim
        c = (torch.arange(self.grid, dtype=torch.float32) + 0.5) / self.grid * 2 - 1
        rows, cols = torch.meshgrid(c, c, indexing="ij")
        self.register_buffer("coords", torch.stack([rows.flatten(), cols.flatten()], -1), persistent=False)

    def forward(self, images: torch.Tensor, poses7: torch.Tensor) -> Dictionary:
        """Context (B, K, 3, S, S), (B, K, 7) -> a dictionary of N = K * (S / 4)^2 entries per scene."""
        b, k = images.shape[:2]
        flat = images.flatten(0, 1)
        keys = self.key_net(flat).flatten(2).transpose(1, 2)                       # (BK, P, Dk)
        p = keys.shape[1]
        patches = F.unfold(F.pad(flat, (2, 2, 2, 2)), PATCH, stride=STRIDE).transpose(1, 2)  # (BK, P, 192)
        pose = poses7.flatten(0, 1).to(keys.dtype)[:, None, :].expand(-1, p, -1)   # each patch: its own image's pose
        coords = self.coords.to(keys.dtype)[None].expand(b * k, -1, -1)
        values = torch.cat([patches.to(keys.dtype), pose, coords, keys], -1)
        return Dictionary(keys.reshape(b, k * p, -1), values.reshape(b, k * p, -1))


class Reader(nn.Module):
    """A query from an 8 x 8 state ([1,1,Dk] -> [1,1,Dk], spatial average) and the dot-product read."""

    def __init__(self, state_channels: int, key_dim: int):
        super().__init__()
        self.query = nn.Sequential(nn.Conv2d(state_channels, key_dim, 1), nn.ReLU(), nn.Conv2d(key_dim, key_dim, 1))

    def weights(self, state: torch.Tensor, d: Dictionary, per_scene: int) -> torch.Tensor:
        """Softmax weights (B, M, N) for states (B * M, C, 8, 8), M = ``per_scene`` states per scene (fp32)."""
        q = wide(self.query(state).mean((2, 3)))                                 # (BM, Dk)
        q = q.unflatten(0, (-1, per_scene))                                        # (B, M, Dk)
        return torch.softmax(torch.bmm(q, wide(d.keys).transpose(1, 2)), -1)

    def forward(self, state: torch.Tensor, d: Dictionary, per_scene: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The read (B * M, Dv) and its weights (B, M, N)."""
        w = self.weights(state, d, per_scene)
        read = torch.bmm(w.to(d.values.dtype), d.values)                            # (B, M, Dv)
        return read.flatten(0, 1), w
