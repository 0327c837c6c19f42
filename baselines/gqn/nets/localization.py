"""The localization network of the reversed GQN (appendix B): a query CNN on the target image, concatenated with
the scene representation, a second CNN down to 4 channels, and one 3-layer MLP per channel with log-softmax
giving the 4 maps on the benchmark's grids (``benchmark.grids``). With attention (``disc_att``), recurrent
attention layers sit between layers 5 and 6 instead of the representation."""

from __future__ import annotations

import torch
from torch import nn

from benchmark.grids import PITCH, YAW, X, Y, Z

from ..presets import Sizes
from .attention import PATCH_VALUES, Dictionary, MatchReader, Reader
from .layers import ConvStack, broadcast, location_coords, wide
from .mixture import MixtureMaps

MAPS = {"xy": X.n * Y.n, "z": Z.n, "yaw": YAW.n, "pitch": PITCH.n}
POSE_READ = 9   # per matching layer, what the heads see of its read: pose 7-vector, patch displacement (2)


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
    result concatenated to the state and mixed back to the state's width (1 x 1 conv). The appendix's reader
    reads once per state, broadcast over its locations; the matching reader (``match``) reads at every
    location, with that location's coordinates beside its read. ``forward`` returns the new state, the weights
    averaged over the layer's queries (B, 1, N) and, for the matching reader, what the heads see of the read
    (B, POSE_READ; None for the appendix's reader)."""

    def __init__(self, channels: int, key_dim: int, value_dim: int, width: int, match: bool = False):
        super().__init__()
        self.match = match
        self.reader = MatchReader(channels, key_dim) if match else Reader(channels, key_dim)
        self.mlp = mlp(value_dim - PATCH_VALUES + 2 if match else value_dim, width, width)
        self.update = nn.Sequential(nn.Conv2d(channels + width, channels, 1), nn.ReLU())

    def forward(self, s: torch.Tensor, d: Dictionary, query: torch.Tensor | None = None,
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``query``: the state the reader's queries come from (default ``s``)."""
        read, w = self.reader(s if query is None else query, d, 1)
        h, wd = s.shape[2], s.shape[3]
        if not self.match:
            a = self.mlp(read)
            return self.update(torch.cat([s, broadcast(a.to(s.dtype), h, wd)], 1)), w, None
        coords = location_coords(h, wd, read.dtype, read.device).repeat(s.shape[0], 1)
        a = self.mlp(torch.cat([read, coords], 1))                                # (B * 64, width)
        a = a.unflatten(0, (s.shape[0], h * wd)).transpose(1, 2).unflatten(2, (h, wd))
        # the heads' direct view of the read: the pose read, and how far the read patch lies from its query,
        # each averaged over the locations
        pose = torch.cat([read[:, :7], read[:, 7:9] - coords], 1).unflatten(0, (s.shape[0], h * wd)).mean(1)
        return self.update(torch.cat([s, a.to(s.dtype)], 1)), w.mean(1, keepdim=True), pose


class Localization(nn.Module):
    def __init__(self, sizes: Sizes, cond_channels: int | None = None, key_dim: int | None = None,
                 value_dim: int | None = None, encoder: nn.Module | None = None):
        """``encoder``: the target's CNN, when it is shared with the context's keys (the matching reader)."""
        super().__init__()
        w = sizes.width
        self.query = encoder if encoder is not None else ConvStack(3, query_spec(w))
        c = self.query.out_channels
        if value_dim is not None:
            self.attention = nn.ModuleList(AttentionLayer(c, key_dim, value_dim, sizes.att_mlp, bool(sizes.att_match))
                                           for _ in range(sizes.att_layers))
            cin = c
        else:
            self.attention = None
            cin = c + cond_channels
        self.second = ConvStack(cin, second_spec(w, sizes.loc_kernel), last_relu=False)
        self.pose_inputs = POSE_READ * sizes.att_layers if value_dim is not None and sizes.att_match else 0
        self.heads = nn.ModuleDict({name: mlp(64 + self.pose_inputs, sizes.mlp_hidden, n) for name, n in MAPS.items()})
        self.mixture = MixtureMaps(sizes.att_layers) if value_dim is not None and sizes.att_mixture else None
        self.match_from_encoder = value_dim is not None and sizes.att_match == 2
        self.record: list[torch.Tensor] | None = None

    def forward(self, target: torch.Tensor, representation: torch.Tensor | None = None,
                dictionary: Dictionary | None = None) -> dict[str, torch.Tensor]:
        """Log-probability maps (fp32): xy (B, 100, 100) [x cell, y cell], z (B, 100), yaw (B, 360), pitch (B, 50)."""
        s = self.query(target)
        encoded = s if self.match_from_encoder else None   # every layer's queries from the target's encoding
        reads, image_w = [], []
        if self.attention is not None:
            for layer in self.attention:
                s, wts, pose = layer(s, dictionary, encoded)
                if self.record is not None:
                    self.record.append(wts.detach())
                if self.mixture is not None:
                    k = dictionary.poses7.shape[1]
                    image_w.append(wts[:, 0].unflatten(1, (k, -1)).sum(-1))          # (B, k)
                if pose is not None:
                    reads.append(pose)
        else:
            s = torch.cat([s, representation.to(s.dtype)], 1)
        f = self.second(s).flatten(2)                                     # (B, 4, 64)
        extra = torch.cat(reads, 1).to(f.dtype) if reads else None
        out = {}
        for i, (name, head) in enumerate(self.heads.items()):
            x = f[:, i] if extra is None else torch.cat([f[:, i], extra], 1)
            out[name] = torch.log_softmax(wide(head(x)), -1)
        out["xy"] = out["xy"].unflatten(1, (X.n, Y.n))
        if self.mixture is not None:
            out = self.mixture(out, dictionary.poses7, image_w)
        return out
