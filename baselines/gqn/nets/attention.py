"""Patch attention (appendix B, "Attention GQN"): a dictionary of every 8 x 8 x 3 patch of every context image
(overlap 4), each with its own image's pose 7-vector, its 2D patch coordinates and its key from the key CNN;
a query from a recurrent state reads it by dot-product softmax.

A scene's dictionary holds only that scene's patches: attention never crosses the episodes of a batch.
Patches are taken from the image padded by 2 pixels, so that the 8 x 8 patches at stride 4 are centred on
the 4 x 4 cells of the key CNN's 8 x 8 map, one patch per key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..presets import Sizes
from .layers import ConvStack, full_precision, location_coords, wide

PATCH, STRIDE = 8, 4
POSITION_GAIN = 5.0       # x, y, z in the matching reader's reads: 1 / the episodes' positional spread
PATCH_VALUES = 3 * PATCH * PATCH  # the leading entries of a value: the patch's pixels
MATCH_TEMPERATURE = 30.0  # the matching reader's initial logit scale (learned)
READ_ROWS = 256           # the generator's matching reader: query rows per product (their logits fit in cache)


def key_spec(w: int) -> list[tuple[int, int, int]]:
    """[2,2,w] [3,1,w] [2,2,2w] [1,1,w] [1,1,w] [1,1,2w]: each output pixel covers a 4 x 4 image cell."""
    return [(2, 2, w), (3, 1, w), (2, 2, 2 * w), (1, 1, w), (1, 1, w), (1, 1, 2 * w)]


@dataclass
class Dictionary:
    """Per scene: ``keys`` (B, N, Dk) and ``values`` (B, N, Dv): patch, pose 7-vector, patch coordinates, key."""

    keys: torch.Tensor
    values: torch.Tensor
    poses7: torch.Tensor | None = None   # (B, K, 7): the context poses as given (the entries are K blocks of patches)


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
        return Dictionary(keys.reshape(b, k * p, -1), values.reshape(b, k * p, -1), poses7)


class Reader(nn.Module):
    """A query from an 8 x 8 state ([1,1,Dk] -> [1,1,Dk], spatial average) and the dot-product read."""

    def __init__(self, state_channels: int, key_dim: int):
        super().__init__()
        self.query = nn.Sequential(nn.Conv2d(state_channels, key_dim, 1), nn.ReLU(), nn.Conv2d(key_dim, key_dim, 1))

    def weights(self, state: torch.Tensor, d: Dictionary, per_scene: int) -> torch.Tensor:
        """Softmax weights (B, M, N) for states (B * M, C, 8, 8), M = ``per_scene`` states per scene (fp32)."""
        q = wide(self.query(state).mean((2, 3)))                                 # (BM, Dk)
        q = q.unflatten(0, (-1, per_scene))                                        # (B, M, Dk)
        with full_precision(q):
            return torch.softmax(torch.bmm(q, wide(d.keys).transpose(1, 2)), -1)

    def forward(self, state: torch.Tensor, d: Dictionary, per_scene: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The read (B * M, Dv) and its weights (B, M, N)."""
        w = self.weights(state, d, per_scene)
        read = torch.bmm(w.to(d.values.dtype), d.values)                            # (B, M, Dv)
        return read.flatten(0, 1), w


class MatchReader(nn.Module):
    """The matching reader (``att_match``): one query per location of the 8 x 8 state instead of one spatial
    mean, and one learned projection applied to both the queries and the keys, whose key CNN is the target's
    own encoder, so that a patch seen in the target and in a context image gives the same vector; both have
    the scene's mean key removed (at initialization the keys are 99% bias) and their cosine is scaled by a
    learned temperature. A copied patch thus scores the maximum from the first step on, and the
    gradient has a match to sharpen rather than a saddle to leave (docs/models.md, "matching")."""

    def __init__(self, state_channels: int, key_dim: int):
        super().__init__()
        # the state is in the key space when it has the key's width (the shared encoder's output and its updates)
        self.state = nn.Identity() if state_channels == key_dim else nn.Conv2d(state_channels, key_dim, 1)
        self.project = nn.Linear(key_dim, key_dim)              # shared by queries and keys
        self.log_temperature = nn.Parameter(torch.tensor(math.log(MATCH_TEMPERATURE)))

    def weights(self, state: torch.Tensor, d: Dictionary, per_scene: int) -> torch.Tensor:
        """Softmax weights (B, M * 64, N) for states (B * M, C, 8, 8): every location of each state (fp32)."""
        q = self.project(self.state(state).flatten(2).transpose(1, 2))      # (BM, 64, Dk)
        q = q.flatten(0, 1).unflatten(0, (-1, per_scene * q.shape[1]))      # (B, M * 64, Dk)
        k = wide(self.project(d.keys))
        mean = k.mean(1, keepdim=True)           # the scene's mean key: what every patch shares (biases, sky)
        qn = F.normalize(wide(q) - mean, dim=-1)
        kn = F.normalize(k - mean, dim=-1)
        with full_precision(qn):
            logits = torch.bmm(qn, kn.transpose(1, 2)) * self.log_temperature.exp().float()
            return torch.softmax(logits, -1)

    def forward(self, state: torch.Tensor, d: Dictionary, per_scene: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The reads (B * M * 64, Dv - 192), one per state location, and the weights (B, M * 64, N)."""
        w = self.weights(state, d, per_scene)
        values = d.values[..., PATCH_VALUES:]    # pose, patch coordinates, key: the patch's pixels are not read
        read = torch.bmm(w.to(values.dtype), values)
        # positions scaled to the trajectories' spread (about 0.2 per episode), like the 7-vector's angle terms
        gain = torch.ones(read.shape[-1], dtype=read.dtype, device=read.device)
        gain[:3] = POSITION_GAIN
        return (read * gain).flatten(0, 1), w


POSE_FREQUENCIES = 32     # the pose kernel's random Fourier features (each a cos and a sin)
POSE_SCALE = 2.0          # their initial frequencies' standard deviation, per unit of the scaled pose
LOCATION_WIDTH = 0.25     # the location term's width in patch coordinates ([-1, 1]; one patch step is 0.25)


def scaled_pose(poses7: torch.Tensor) -> torch.Tensor:
    """The 7-vector with x, y, z times POSITION_GAIN, so positions and angle terms vary alike in an episode."""
    gain = torch.ones(7, dtype=poses7.dtype, device=poses7.device)
    gain[:3] = POSITION_GAIN
    return poses7 * gain


class PoseKernel(nn.Module):
    """A learned shift-invariant kernel between poses: the mean of cos(w_j . (u - v)) over learned frequencies
    w_j, 1 when the two poses are equal (random Fourier features: [cos, sin] of w . u dotted with v's)."""

    def __init__(self) -> None:
        super().__init__()
        self.freq = nn.Parameter(torch.randn(POSE_FREQUENCIES, 7) * POSE_SCALE)

    def features(self, poses7: torch.Tensor) -> torch.Tensor:
        """(..., 7) -> (..., 2F), so that features(u) . features(v) is the kernel."""
        a = wide(scaled_pose(poses7)) @ self.freq.t().to(wide(poses7).dtype)
        return torch.cat([torch.cos(a), torch.sin(a)], -1) / math.sqrt(POSE_FREQUENCIES)


class GenMatchReader(nn.Module):
    """``gen_att``'s matching reader (``gen_match``): one query per location of the 8 x 8 state, scored against
    every patch by three terms (docs/models.md, "matching"):
    - the query pose against the patch's image pose, by a learned pose kernel (1 at equal poses), so that even
      the first layer, whose state is still zero, reads the context images nearest the query;
    - the query location against the patch's coordinates (a Gaussian of width LOCATION_WIDTH), so that a
      location reads the patches that lie where it lies;
    - the state's content against the patch keys, by a centred cosine.
    Each term has a learned scale; each location's read is its own. The values (patch pixels, pose, coordinates,
    key) are first projected to ``rank`` channels, once per context: the reads, a softmax-weighted sum per
    location, then cost ``rank`` rather than the full value width per candidate and location."""

    def __init__(self, state_channels: int, key_dim: int, value_dim: int, rank: int):
        super().__init__()
        self.query = nn.Sequential(nn.Conv2d(state_channels, key_dim, 1), nn.ReLU(), nn.Conv2d(key_dim, key_dim, 1))
        self.project = nn.Linear(key_dim, key_dim)
        self.value = nn.Linear(value_dim, rank)
        self.pose = PoseKernel()
        self.log_scale = nn.Parameter(torch.tensor([math.log(MATCH_TEMPERATURE), 0.0, 0.0]))  # pose, location, content

    def rows(self, state: torch.Tensor, d: Dictionary, per_scene: int,
             query7: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The logits' factors for states (B * M, C, 8, 8) at query poses (B * M, 7): query rows (B, M * 64, E)
        and key rows (B, N, E) (fp32), whose products are the logits.

        The three terms as one product of [content | pose features | location] rows: the pose kernel is a dot
        product of its features, and the location term -|a - b|^2 / 2w^2 is (a . b - |b|^2 / 2) / w^2 up to
        -|a|^2 / 2w^2, the same for a row's every entry, which the softmax ignores."""
        h, w = state.shape[2], state.shape[3]
        n_img = d.poses7.shape[1]
        per_img = d.keys.shape[1] // n_img
        q = self.query(state).flatten(2).transpose(1, 2)                           # (BM, 64, Dk)
        k = wide(self.project(d.keys))
        mean = k.mean(1, keepdim=True)
        kn = F.normalize(k - mean, dim=-1)                                          # (B, N, Dk)
        qn = F.normalize(wide(self.project(q)).unflatten(0, (-1, per_scene)).flatten(1, 2) - mean, dim=-1)
        scale = self.log_scale.exp().float()
        with full_precision(qn):
            b, m, hw = qn.shape[0], per_scene, h * w
            fq = self.pose.features(query7).unflatten(0, (-1, m))                   # (B, M, 2F)
            fk = self.pose.features(d.poses7).repeat_interleave(per_img, 1)          # (B, N, 2F)
            loc = location_coords(h, w, qn.dtype, qn.device)       # query locations = the patches' coordinates
            ploc = loc.repeat(n_img, 1)                                              # (N, 2)
            lw = scale[1] / LOCATION_WIDTH ** 2
            query = torch.cat([scale[2] * qn, scale[0] * fq.repeat_interleave(hw, 1),
                               (lw * loc).expand(b, m, hw, 2).flatten(1, 2), lw.expand(b, m * hw, 1)], -1)
            key = torch.cat([kn, fk, ploc.expand(b, -1, -1),
                             (-0.5 * (ploc ** 2).sum(-1, keepdim=True)).expand(b, -1, -1)], -1)
        return query, key

    def weights(self, state: torch.Tensor, d: Dictionary, per_scene: int, query7: torch.Tensor) -> torch.Tensor:
        """Softmax weights (B, M * 64, N) for states (B * M, C, 8, 8) at query poses (B * M, 7) (fp32)."""
        query, key = self.rows(state, d, per_scene, query7)
        with full_precision(query):
            return torch.softmax(torch.bmm(query, key.transpose(1, 2)), -1)

    def forward(self, state: torch.Tensor, d: Dictionary, per_scene: int, query7: torch.Tensor,
                keep_weights: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The reads (B * M, 64, rank), one per state location, and the weights (B, M * 64, N) when
        ``keep_weights``, else None. Without them the rows go READ_ROWS at a time, so that their logits stay in
        cache (2.3x faster for 256 candidates; each row's softmax and read are its own, so the result is the
        same)."""
        values = self.value(d.values)                                               # (B, N, rank)
        query, key = self.rows(state, d, per_scene, query7)
        kt = key.transpose(1, 2)
        step = query.shape[1] if keep_weights else READ_ROWS   # kept weights: all rows in one block
        reads = []
        for lo in range(0, query.shape[1], step):
            with full_precision(query):
                w = torch.softmax(torch.bmm(query[:, lo:lo + step], kt), -1)
            reads.append(torch.bmm(w.to(values.dtype), values))                     # (B, rows, rank)
        read = torch.cat(reads, 1) if len(reads) > 1 else reads[0]
        return read.unflatten(1, (per_scene, -1)).flatten(0, 1), (w if keep_weights else None)
