"""The four localizers' networks: ``gen`` and ``gen_att`` (GQN, with patch attention) and ``disc`` and
``disc_att`` (the reversed GQN, with recurrent attention); :func:`build` makes one from a preset."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from benchmark.belief import COMPONENTS
from benchmark.grids import PITCH, YAW, X, Y, Z

from .config import SIGMA_END
from .nets.attention import PatchDictionary
from .nets.draw import Condition, Draw, Prepared, normal_loglik
from .nets.localization import Localization
from .nets.panorama import Panorama
from .nets.representation import Representation
from .presets import GENERATIVE, MODELS, Sizes


def cell_targets(poses5: np.ndarray) -> np.ndarray:
    """True cells (N, 4) of poses (N, 5) on the benchmark's grids: flat xy, z, yaw, pitch (values outside a
    linear grid count in its edge cell, as the benchmark scores them)."""
    p = np.asarray(poses5, dtype=np.float64)
    return np.stack([X.index(p[:, 0]) * Y.n + Y.index(p[:, 1]), Z.index(p[:, 2]), YAW.index(p[:, 3]),
                     PITCH.index(p[:, 4])], 1)


class Context(nn.Module):
    """The context encoder shared by both directions: the summed representation, or the patch dictionary."""

    def __init__(self, sizes: Sizes, attention: bool):
        super().__init__()
        self.attention = attention
        self.net = PatchDictionary(sizes) if attention else Representation(sizes)

    def dims(self) -> dict[str, int]:
        """What a decoder needs to take this conditioning: the representation's channels, or the dictionary's
        key and value sizes."""
        if self.attention:
            return {"key_dim": self.net.key_dim, "value_dim": self.net.value_dim}
        return {"cond_channels": self.net.channels}

    def forward(self, images: torch.Tensor, poses7: torch.Tensor) -> Condition:
        if self.attention:
            return Condition(dictionary=self.net(images, poses7))
        rep, bins = self.net(images, poses7)
        return Condition(representation=rep, bins=bins)


def _pixel_sigma(std: torch.Tensor | None, sigma: float) -> torch.Tensor | float:
    """The output's standard deviation: ``sigma``, or with ``gen_variance`` the predicted ``std`` widened by what
    ``sigma`` exceeds :data:`SIGMA_END` (the training's annealing)."""
    return sigma if std is None else std + max(0.0, sigma - SIGMA_END)


class GenerativeGQN(nn.Module):
    def __init__(self, sizes: Sizes, attention: bool):
        super().__init__()
        self.sizes = sizes
        self.context = Context(sizes, attention)
        self.draw = Draw(sizes, **self.context.dims())

    def prepare(self, images: torch.Tensor, poses7: torch.Tensor, target: torch.Tensor | None) -> Prepared:
        return self.draw.prepare(self.context(images, poses7), target)

    def elbo_terms(self, p: Prepared, query7: torch.Tensor, target: torch.Tensor, sigma: float, m: int = 1,
                   noise: bool | list[torch.Tensor] = False,
                   generator: torch.Generator | None = None,
                   log_ratio: list[torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Reconstruction log-likelihood (B * M,) and KL per layer (B * M, L) of ``target`` (B, 3, S, S) at the
        query poses (B * M, 7), M per episode; posterior means unless ``noise`` (``log_ratio``: see
        :meth:`Draw.run`). ``sigma`` is the output's standard deviation; with ``gen_variance`` the predicted
        one is used, widened by what ``sigma`` exceeds :data:`SIGMA_END` (the training's annealing)."""
        mean, kl, _, std = self.draw.run(p, query7, m, target=target, noise=noise, generator=generator,
                                         log_ratio=log_ratio)
        x = target.repeat_interleave(m, 0) if m > 1 else target
        return normal_loglik(x, mean, _pixel_sigma(std, sigma)), kl

    def prior_loglik(self, p: Prepared, query7: torch.Tensor, target: torch.Tensor, sigma: float,
                     m: int = 1) -> torch.Tensor:
        """log N(target | the prior-mean image, its sigma) (B * M,) at the query poses: the decoder's density of
        the target with every latent at its prior mean, no posterior seen (``sigma`` as in :meth:`elbo_terms`)."""
        mean, _, _, std = self.draw.run(p, query7, m)
        x = target.repeat_interleave(m, 0) if m > 1 else target
        return normal_loglik(x, mean, _pixel_sigma(std, sigma))

    def forward(self, images: torch.Tensor, poses7: torch.Tensor, target: torch.Tensor, target7: torch.Tensor,
                sigma: float, noise: bool | list[torch.Tensor] = True,
                generator: torch.Generator | None = None,
                other7: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        """Training: reconstruction log-likelihood (B,) and KL per layer (B, L) with reparameterized latents;
        given ``other7`` (B, 7), other poses of the targets, also the posterior-mean ELBO there less the one at
        the true pose (B,): the score difference the localizer ranks them by."""
        p = self.prepare(images, poses7, target)
        ll, kl = self.elbo_terms(p, target7, target, sigma, 1, noise, generator)
        if other7 is None:
            return ll, kl
        ll2, kl2 = self.elbo_terms(p, torch.stack([target7, other7], 1).flatten(0, 1), target, sigma, 2)
        elbo = (ll2 - kl2.sum(1)).unflatten(0, (-1, 2))
        return ll, kl, elbo[:, 1] - elbo[:, 0]

    def latent_shape(self) -> tuple[int, int, int]:
        return (self.sizes.z_channels, 8, 8)

    def sample(self, images: torch.Tensor, poses7: torch.Tensor, query7: torch.Tensor, m: int = 1,
               noise: bool = True, generator: torch.Generator | None = None,
               z_given: list[torch.Tensor] | None = None) -> torch.Tensor:
        """Mean images (B * M, 3, S, S) at query poses from the prior (the images of the paper's Figure 3)."""
        mean, _, _, _ = self.draw.run(self.prepare(images, poses7, None), query7, m, noise=noise,
                                      generator=generator, z_given=z_given)
        return mean


class DiscriminativeGQN(nn.Module):
    def __init__(self, sizes: Sizes, attention: bool):
        super().__init__()
        self.sizes = sizes
        self.context = Context(sizes, attention)
        shared = self.context.net.key_net if attention and sizes.att_match else None
        self.loc = Localization(sizes, **self.context.dims(), encoder=shared)
        self.panorama = Panorama(sizes) if sizes.rep_panorama and not attention else None
        self.record: list[torch.Tensor] | None = None   # the panorama's per-image weights, when set to a list

    def forward(self, images: torch.Tensor, poses7: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
        c = self.context(images, poses7)
        maps = self.loc(target, c.representation, c.dictionary)
        if self.panorama is not None:
            maps = self.panorama(maps, target, images, poses7, self.record)
        return maps

    @staticmethod
    def nll(maps: dict[str, torch.Tensor], cells: torch.Tensor) -> torch.Tensor:
        """Negative log-likelihood (B, 4) of the true cells (B, 4) (from :func:`cell_targets`) in each map."""
        out = []
        for i, name in enumerate(COMPONENTS):
            lp = maps[name].flatten(1)
            out.append(-lp.gather(1, cells[:, i:i + 1]).squeeze(1))
        return torch.stack(out, 1)


def build(model: str, sizes: Sizes) -> GenerativeGQN | DiscriminativeGQN:
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; choose one of {', '.join(MODELS)}")
    cls = GenerativeGQN if model in GENERATIVE else DiscriminativeGQN
    return cls(sizes.for_model(model), attention=model.endswith("_att"))  # another model's recipe keys: off


def set_precision(net: nn.Module, precision: str) -> nn.Module:
    """Prepare ``net`` for ``precision`` (resolved: bf16, fp32 or fp64): channels_last memory for bf16 (the fast
    layout of bf16 convolutions), float64 weights for fp64. Returns the network."""
    if precision == "bf16":
        net = net.to(memory_format=torch.channels_last)
        if hasattr(net, "draw"):
            net.draw.channels_last = True
    elif precision == "fp64":
        net = net.double()
    return net


def autocast(device: str, precision: str) -> torch.autocast:
    """bf16 autocast on ``device`` when ``precision`` is bf16, else a region that changes nothing."""
    return torch.autocast(device.split(":")[0], dtype=torch.bfloat16, enabled=precision == "bf16")
