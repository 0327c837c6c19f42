"""The DRAW generator of GQN on an 8 x 8 canvas (appendix B): L conv-LSTM layers (weights not shared), 8 x 8 x H
recurrent state and canvas, the conditioning (scene representation or attention read) and the query pose injected
by addition into the LSTM gates' biases, an inference LSTM for the ELBO, and a Normal output of fixed sigma (or,
with ``gen_variance``, of a standard deviation per pixel that the decoder predicts from its canvas).

Shapes: per-episode tensors have a leading B; per-candidate rows have B * M (M query poses per episode, grouped by
episode). Everything a candidate does not change (the representation's and the target image's bias terms) is
computed once per episode, so scoring M candidates costs M runs of the recurrent cells only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..presets import Sizes
from .attention import Dictionary, GenMatchReader, Reader
from .layers import full_precision, wide
from .panorama import bin_centres, yaw_of

CANVAS = 8
PIXEL_CHANNELS = 48  # a 32 x 32 image's 4 x 4 blocks as channels at 8 x 8 (pixel_unshuffle)
STD_FLOOR = 0.02     # gen_variance: the smallest per-pixel standard deviation (about 5 of 255 grey levels)
STD_START = 0.3      # gen_variance: the head's initial standard deviation everywhere (the fixed sigma's value)
TOWARD_KAPPA = 10.0  # gen_panorama: the yaw kernel's initial concentration (e^-1.8 at 35 degrees, half the view)


@dataclass
class Condition:
    """What the generator is conditioned on, per episode: a scene representation (B, R, 8, 8) or a dictionary;
    with ``gen_panorama``, also the yaw bins' mean representations (B, Bn, R, 8, 8) and log counts (B, Bn)."""

    representation: torch.Tensor | None = None
    dictionary: Dictionary | None = None
    bins: tuple[torch.Tensor, torch.Tensor] | None = None


@dataclass
class Prepared:
    """Per-episode bias terms: from the representation (gen) and from the target image (ELBO), per layer."""

    cond: Condition
    rep_bias: list[torch.Tensor] | None      # per layer (B, 8H, 8, 8): generator and inference halves
    image_bias: list[torch.Tensor] | None    # per layer (B, 4H, 8, 8), inference only

    def slice(self, lo: int, hi: int) -> Prepared:
        """The episodes ``lo:hi`` alone (views)."""
        return self.take(slice(lo, hi))

    def take(self, idx: slice | list[int]) -> Prepared:
        """The episodes ``idx``: a slice (views), or a list of indices (repeats allowed, copies)."""
        c = self.cond
        d = None if c.dictionary is None else Dictionary(
            c.dictionary.keys[idx], c.dictionary.values[idx],
            None if c.dictionary.poses7 is None else c.dictionary.poses7[idx])
        bins = None if c.bins is None else (c.bins[0][idx], c.bins[1][idx])
        cond = Condition(None if c.representation is None else c.representation[idx], d, bins)

        def pick(xs: list[torch.Tensor] | None) -> list[torch.Tensor] | None:
            return None if xs is None else [x[idx] for x in xs]

        return Prepared(cond, pick(self.rep_bias), pick(self.image_bias))


def _lstm(gates: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    i, f, o, g = gates.chunk(4, 1)
    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    return torch.sigmoid(o) * torch.tanh(c), c


def _std(s: torch.Tensor) -> torch.Tensor:
    return F.softplus(wide(s)) + 1e-4


def gaussian_kl(mq: torch.Tensor, sq: torch.Tensor, mp: torch.Tensor, sp: torch.Tensor) -> torch.Tensor:
    """KL(N(mq, sq) || N(mp, sp)) summed over all but the first dimension (fp32)."""
    kl = torch.log(sp / sq) + (sq ** 2 + (mq - mp) ** 2) / (2 * sp ** 2) - 0.5
    return kl.flatten(1).sum(1)


def normal_loglik(x: torch.Tensor, mean: torch.Tensor, sigma: float | torch.Tensor) -> torch.Tensor:
    """log N(x | mean, sigma^2) summed over pixels, per row (fp32); ``sigma`` one value or one per pixel."""
    if isinstance(sigma, torch.Tensor):
        s = wide(sigma)
        d = (wide(x) - wide(mean)) / s
        return (-0.5 * d * d - torch.log(s)).flatten(1).sum(1) - x[0].numel() * 0.5 * math.log(2 * math.pi)
    d = (wide(x) - wide(mean)) / sigma
    return (-0.5 * d * d).flatten(1).sum(1) - x[0].numel() * (math.log(sigma) + 0.5 * math.log(2 * math.pi))


def _eps(noise: bool | list[torch.Tensor], i: int, like: torch.Tensor,
         generator: torch.Generator | None) -> torch.Tensor:
    if isinstance(noise, list):
        return noise[i].to(like.device)
    return torch.randn(like.shape, generator=generator, device=like.device)


def _log_normal(z: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """log N(z; mean, std^2) per element, in at least fp32."""
    z, mean, std = (wide(t) for t in (z, mean, std))
    return -0.5 * ((z - mean) / std) ** 2 - torch.log(std) - 0.5 * math.log(2 * math.pi)


def _bias_map(conv: nn.Conv2d, like: torch.Tensor, channels: int | None = None) -> torch.Tensor:
    """What ``conv`` gives on an all-zero input shaped as ``like`` (rows and 8 x 8 of it): its bias, in
    ``like``'s dtype, at every position."""
    c = conv.out_channels if channels is None else channels
    b = conv.bias.to(like.dtype)[None, :, None, None]
    return b.expand(like.shape[0], c, like.shape[2], like.shape[3])


class DrawLayer(nn.Module):
    def __init__(self, sizes: Sizes, cond_channels: int | None, value_dim: int | None, key_dim: int | None):
        super().__init__()
        h, k, zc = sizes.hidden, sizes.lstm_kernel, sizes.z_channels
        self.gen = nn.Conv2d(h + zc, 4 * h, k, padding=k // 2)           # on [h_g, z]
        self.inf = nn.Conv2d(2 * h, 4 * h, k, padding=k // 2)            # on [h_e, h_g]
        self.image = nn.Conv2d(PIXEL_CHANNELS, 4 * h, k, padding=k // 2)             # target image features -> inference
        self.pose = nn.Linear(7, 8 * h)                                  # query pose -> both biases
        self.prior = nn.Conv2d(h, 2 * zc, k, padding=k // 2)
        self.posterior = nn.Conv2d(h, 2 * zc, k, padding=k // 2)
        self.canvas = nn.Conv2d(h, h, 1)
        self.rep = nn.Conv2d(cond_channels, 8 * h, k, padding=k // 2) if cond_channels else None
        # the representation toward the query's yaw (gen_panorama) -> both biases
        self.toward = nn.Conv2d(cond_channels + PIXEL_CHANNELS, 8 * h, 1) if cond_channels and sizes.gen_panorama else None
        self.match = bool(sizes.gen_match) and value_dim is not None
        if value_dim is not None and self.match:                          # one read per location -> its biases
            self.reader = GenMatchReader(h, key_dim, value_dim, sizes.gen_match)
            self.read = nn.Conv2d(sizes.gen_match, 8 * h, 1)
        elif value_dim is not None:
            self.reader = Reader(h, key_dim)
            self.read = nn.Linear(value_dim, 8 * h)                      # attention read -> both biases
        else:
            self.reader = None


class Draw(nn.Module):
    def __init__(self, sizes: Sizes, cond_channels: int | None = None, value_dim: int | None = None,
                 key_dim: int | None = None, image_size: int = 32):
        super().__init__()
        if (cond_channels is None) == (value_dim is None):
            raise ValueError("give either cond_channels (representation) or value_dim (attention)")
        self.sizes = sizes
        self.factor = image_size // CANVAS
        self.layers = nn.ModuleList(DrawLayer(sizes, cond_channels, value_dim, key_dim) for _ in range(sizes.layers))
        for w in (self.layers[0].inf.weight, self.layers[0].prior.weight):
            w.requires_grad_(False)  # they multiply the zero initial states only: never trained, and unused
        self.out = nn.Conv2d(sizes.hidden, 3 * self.factor ** 2, 1)
        self.scale = None
        if sizes.gen_variance:
            # starts at STD_START everywhere (zero weights), so weights trained with the fixed sigma load unchanged
            self.scale = nn.Conv2d(sizes.hidden, 3 * self.factor ** 2, 1)
            nn.init.zeros_(self.scale.weight)
            nn.init.constant_(self.scale.bias, math.log(math.expm1(STD_START - STD_FLOOR)))
        if sizes.gen_panorama and cond_channels:
            self.register_buffer("centres", bin_centres(sizes.gen_panorama), persistent=False)
            self.log_kappa = nn.Parameter(torch.tensor(math.log(TOWARD_KAPPA)))
        self.record: list[torch.Tensor] | None = None   # set to a list to collect attention weights per layer
        self.channels_last = False
        self.zero_start = True  # the first layer's convolutions of the zero states taken as their biases (run())

    def prepare(self, cond: Condition, target: torch.Tensor | None = None) -> Prepared:
        """Per-episode bias terms; ``target`` (B, 3, S, S) for the ELBO."""
        rep = None
        if cond.representation is not None:
            rep = [layer.rep(cond.representation) for layer in self.layers]
        img = None
        if target is not None:
            x = F.pixel_unshuffle(target, self.factor)
            img = [layer.image(x) for layer in self.layers]
        return Prepared(cond, rep, img)

    def toward(self, bins: tuple[torch.Tensor, torch.Tensor], v: torch.Tensor, m: int) -> torch.Tensor:
        """The representation and pixels seen toward each query's yaw (B * M, R + 48, 8, 8): the bins' means weighted by a von
        Mises kernel on the yaw (learned concentration) times each bin's count (empty bins weigh nothing), i.e.
        the kernel-weighted mean of the context images' representations."""
        mean, log_count = bins
        yaw = yaw_of(v).unflatten(0, (-1, m))                                       # (B, M)
        with full_precision(mean):
            logits = self.log_kappa.exp().float() * torch.cos(yaw[..., None] - self.centres) + log_count[:, None]
            w = torch.softmax(logits, -1)                                           # (B, M, Bn)
            out = torch.bmm(w, wide(mean).flatten(2))                               # (B, M, R * 64)
        return out.unflatten(2, mean.shape[2:]).flatten(0, 1).to(mean.dtype)

    def _biases(self, layer: DrawLayer, i: int, p: Prepared, h_g: torch.Tensor, v: torch.Tensor,
                m: int, toward: torch.Tensor | None = None) -> torch.Tensor:
        """(B, M, 8H, 8, 8) or broadcastable: conditioning + pose bias of both cells for rows of M per episode."""
        b = layer.pose(v)[:, :, None, None]
        if layer.match:
            read, w = layer.reader(h_g, p.cond.dictionary, m, v, self.record is not None)  # (B * M, 64, rank)
            if self.record is not None:
                self.record.append(w.detach())
            grid = read.transpose(1, 2).unflatten(2, (h_g.shape[2], h_g.shape[3])).to(h_g.dtype)
            return (b + layer.read(grid)).unflatten(0, (-1, m))
        if layer.reader is not None:
            read, w = layer.reader(h_g, p.cond.dictionary, m)
            if self.record is not None:
                self.record.append(w.detach())
            b = b + layer.read(read)[:, :, None, None]
            return b.unflatten(0, (-1, m))
        if toward is not None:
            b = b + layer.toward(toward.to(layer.toward.weight.dtype))
        return b.unflatten(0, (-1, m)) + p.rep_bias[i][:, None]

    def run(self, p: Prepared, v: torch.Tensor, m: int, target: torch.Tensor | None = None,
            noise: bool | list[torch.Tensor] = False,
            z_given: list[torch.Tensor] | None = None, generator: torch.Generator | None = None,
            log_ratio: list[torch.Tensor] | None = None,
            ) -> tuple[torch.Tensor, torch.Tensor | None, list[torch.Tensor], torch.Tensor | None]:
        """Run the L layers for rows ``v`` (B * M, 7). With ``target`` (the ELBO path) z comes from the posterior
        (its mean, or a reparameterized sample when ``noise``: True draws it from ``generator``, a list gives
        the standard normal noise per layer); without, from the prior (its mean unless ``noise``), or
        ``z_given`` per layer. Returns the mean image (B * M, 3, S, S), the KL per layer
        (B * M, L) on the ELBO path, the z used, and with ``gen_variance`` the standard deviation per pixel
        (B * M, 3, S, S; None without). ``log_ratio`` (a list, on the ELBO path with sampled z):
        each layer's log p(z) - log q(z | target) of the sample, summed over its latents (B * M,), is appended."""
        n = v.shape[0]
        hsz = self.sizes.hidden
        dev = v.device
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        zeros = torch.zeros(n, hsz, CANVAS, CANVAS, device=dev, dtype=self.out.weight.dtype).contiguous(memory_format=fmt)
        h_g = c_g = u = h_e = c_e = zeros
        kls, zs = [], []
        toward = None if p.cond.bins is None else self.toward(p.cond.bins, v, m)
        for i, layer in enumerate(self.layers):
            bias = self._biases(layer, i, p, h_g, v, m, toward)
            bg, be = bias[:, :, : 4 * hsz], bias[:, :, 4 * hsz:]
            first = i == 0 and self.zero_start  # the states are still zero: a convolution of them is its bias
            mp, sp = wide(_bias_map(layer.prior, h_g) if first else layer.prior(h_g)).chunk(2, 1)
            sp = _std(sp)
            if target is not None:
                ge = (_bias_map(layer.inf, h_g, 4 * hsz) if first else layer.inf(torch.cat([h_e, h_g], 1)))
                ge = ge.unflatten(0, (-1, m)) + be + p.image_bias[i][:, None]
                h_e, c_e = _lstm(ge.flatten(0, 1), c_e)
                mq, sq = wide(layer.posterior(h_e)).chunk(2, 1)
                sq = _std(sq)
                z = mq + sq * _eps(noise, i, mq, generator) if noise is not False else mq
                kls.append(gaussian_kl(mq, sq, mp, sp))
                if log_ratio is not None:
                    log_ratio.append((_log_normal(z, mp, sp) - _log_normal(z, mq, sq)).flatten(1).sum(1))
            elif z_given is not None:
                z = z_given[i]
            else:
                z = mp + sp * _eps(noise, i, mp, generator) if noise is not False else mp
            zs.append(z)
            if first:
                w = layer.gen.weight[:, hsz:]  # the z channels' part; h_g's is multiplied by zero
                gg = F.conv2d(z.to(h_g.dtype), w, layer.gen.bias, padding=layer.gen.padding)
            else:
                gg = layer.gen(torch.cat([h_g, z], 1))
            gg = gg.unflatten(0, (-1, m)) + bg
            h_g, c_g = _lstm(gg.flatten(0, 1), c_g)
            u = u + layer.canvas(h_g)
        with torch.autocast(u.device.type, enabled=False):  # the output layer in full precision: it sets the ELBO
            mean = torch.sigmoid(F.pixel_shuffle(self.out(wide(u)), self.factor))
            std = None
            if self.scale is not None:
                std = F.softplus(F.pixel_shuffle(self.scale(wide(u)), self.factor)) + STD_FLOOR
        return mean, (torch.stack(kls, 1) if kls else None), zs, std
