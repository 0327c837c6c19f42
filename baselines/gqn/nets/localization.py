"""The localization network of the reversed GQN (appendix B): a query CNN on the target image, concatenated with
the scene representation, a second CNN down to 4 channels, and one 3-layer MLP per channel with log-softmax
giving the 4 maps on the benchmark's grids (``benchmark.grids``). With attention (``disc_att``), recurrent
attention layers sit between layers 5 and 6 instead of the representation."""

from __future__ import annotations

import torch
from torch import nn

from benchmark.grids import PITCH, YAW, X, Y, Z

from ..presets import Sizes
from .attention import Dictionary, Reader
from .layers import ConvStack, broadcast, wide

MAPS = {"xy": X.n * Y.n, "z": Z.n, "yaw": YAW.n, "pitch": PITCH.n}


def query_spec(w: int) -> list[tuple[int, int, int]]:
    """[3,2,w] [3,2,2w] [3,1,2w] [1,1,2w] [1,1,2w] (layers 1-5)."""
    return [(3, 2, w), (3, 2, 2 * w), (3, 1, 2 * w), (1, 1, 2 * w), (1, 1, 2 * w)]


def second_spec(w: int, k: int) -> list[tuple[int, int, int]]:
    """[3,1,2w] x 3, [k,1,4] (layers 6-9)."""
    return [(3, 1, 2 * w), (3, 1, 2 * w), (3, 1, 2 * w), (k, 1, 4)]


def mlp(cin: int, hidden: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cin, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, cout))


class AttentionLayer(nn.Module):
    """One recurrent attention layer of disc_att: query from the state, read, a 3-layer MLP on the read, the
    result concatenated to the state and mixed back to the state's width (1 x 1 conv)."""

    def __init__(self, channels: int, key_dim: int, value_dim: int, width: int):
        super().__init__()
        self.reader = Reader(channels, key_dim)
        self.mlp = mlp(value_dim, width, width)
        self.update = nn.Sequential(nn.Conv2d(channels + width, channels, 1), nn.ReLU())

    def forward(self, s: torch.Tensor, d: Dictionary) -> tuple[torch.Tensor, torch.Tensor]:
        read, w = self.reader(s, d, 1)
        a = self.mlp(read)
        return self.update(torch.cat([s, broadcast(a.to(s.dtype), s.shape[2], s.shape[3])], 1)), w


class Localization(nn.Module):
    def __init__(self, sizes: Sizes, cond_channels: int | None = None, key_dim: int | None = None,
                 value_dim: int | None = None):
        super().__init__()
        w = sizes.width
        self.query = ConvStack(3, query_spec(w))
        c = self.query.out_channels
        if value_dim is not None:
            self.attention = nn.ModuleList(AttentionLayer(c, key_dim, value_dim, sizes.att_mlp)
                                           for _ in range(sizes.att_layers))
            cin = c
        else:
            self.attention = None
            cin = c + cond_channels
        self.second = ConvStack(cin, second_spec(w, sizes.loc_kernel), last_relu=False)
        self.heads = nn.ModuleDict({name: mlp(64, sizes.mlp_hidden, n) for name, n in MAPS.items()})
        self.record: list[torch.Tensor] | None = None

    def forward(self, target: torch.Tensor, representation: torch.Tensor | None = None,
                dictionary: Dictionary | None = None) -> dict[str, torch.Tensor]:
        """Log-probability maps (fp32): xy (B, 100, 100) [x cell, y cell], z (B, 100), yaw (B, 360), pitch (B, 50)."""
        s = self.query(target)
        if self.attention is not None:
            for layer in self.attention:
                s, wts = layer(s, dictionary)
                if self.record is not None:
                    self.record.append(wts.detach())
        else:
            s = torch.cat([s, representation.to(s.dtype)], 1)
        f = self.second(s).flatten(2)                                     # (B, 4, 64)
        out = {}
        for i, (name, head) in enumerate(self.heads.items()):
            out[name] = torch.log_softmax(wide(head(f[:, i])), -1)
        out["xy"] = out["xy"].unflatten(1, (X.n, Y.n))
        return out
