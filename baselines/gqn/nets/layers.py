"""Small building blocks: a conv stack written as the appendix writes it, ``[k, s, c]`` per layer."""

from __future__ import annotations

import torch
from torch import nn


def conv(cin: int, cout: int, k: int, s: int = 1) -> nn.Conv2d:
    """A conv whose output is ``ceil(size / s)``: stride-2 kernels of 2 need no padding, odd kernels pad k // 2."""
    pad = 0 if k == s else k // 2
    return nn.Conv2d(cin, cout, k, stride=s, padding=pad)


class ConvStack(nn.Sequential):
    """Conv layers ``spec`` = [(k, s, c), ...] with ReLU after each (and after the last when ``last_relu``)."""

    def __init__(self, cin: int, spec: list[tuple[int, int, int]], last_relu: bool = True):
        mods: list[nn.Module] = []
        for i, (k, s, c) in enumerate(spec):
            mods.append(conv(cin, c, k, s))
            if last_relu or i < len(spec) - 1:
                mods.append(nn.ReLU())
            cin = c
        super().__init__(*mods)
        self.spec = list(spec)
        self.out_channels = cin


def broadcast(v: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(N, C) -> (N, C, h, w)."""
    return v[:, :, None, None].expand(-1, -1, h, w)


def wide(t: torch.Tensor) -> torch.Tensor:
    """At least fp32 (sums, softmax and likelihoods stay in fp32 under bf16 autocast; fp64 stays fp64)."""
    return t if t.dtype == torch.float64 else t.float()


def full_precision(t: torch.Tensor) -> torch.autocast:
    """A region where autocast is off on ``t``'s device, so that matrix products run in the inputs' dtype (fp32)
    and not in bf16 (autocast casts ``bmm`` inputs down whatever their dtype)."""
    return torch.autocast(t.device.type, enabled=False)


def location_coords(h: int, w: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(h * w, 2) row and column centres in [-1, 1], row-major (the patch dictionary's own coordinates)."""
    r = (torch.arange(h, dtype=dtype, device=device) + 0.5) / h * 2 - 1
    c = (torch.arange(w, dtype=dtype, device=device) + 0.5) / w * 2 - 1
    rows, cols = torch.meshgrid(r, c, indexing="ij")
    return torch.stack([rows.flatten(), cols.flatten()], -1)
