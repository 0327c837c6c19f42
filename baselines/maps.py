"""Building belief maps from weighted pose hypotheses (mixtures over the context poses)."""

from __future__ import annotations

import numpy as np

from benchmark.belief import PoseBelief, log_normalize
from benchmark.grids import PITCH, YAW, X, Y, Z


def _mix(logk: np.ndarray, logw: np.ndarray, axes: tuple[int, ...], floor: float) -> np.ndarray:
    """log of ((1 - floor) * sum_i w_i K_i + floor * uniform), K_i normalized over the grid."""
    kern = log_normalize(logk, axes)                                  # (B, k, ...) each kernel sums to 1
    w = logw.reshape(logw.shape + (1,) * len(axes))
    m = np.max(kern + w, axis=1, keepdims=True)
    mix = np.squeeze(m, 1) + np.log(np.sum(np.exp(kern + w - m), axis=1))
    n = int(np.prod([kern.shape[a] for a in axes]))
    both = np.stack([np.log1p(-floor) + mix, np.full(mix.shape, np.log(floor / n))]) if floor > 0 else mix[None]
    mm = both.max(0)
    return mm + np.log(np.exp(both - mm).sum(0))


def mixture_belief(poses: np.ndarray, logw: np.ndarray, sigma_xy: float, sigma_z: float, kappa_yaw: float,
                   sigma_pitch: float, floor: float) -> PoseBelief:
    """Belief from hypotheses ``poses`` (B, k, 5) with log-weights (B, k) summing to one per episode:
    Gaussian kernels in x, y, z and pitch, von Mises in yaw, mixed with a ``floor`` of uniform mass."""
    logw = logw - np.log(np.exp(logw).sum(1, keepdims=True))
    px, py = poses[..., 0, None, None], poses[..., 1, None, None]
    lx = -((X.centres[None, None, :, None] - px) ** 2 + (Y.centres[None, None, None, :] - py) ** 2) / (2 * sigma_xy**2)
    lz = -((Z.centres - poses[..., 2, None]) ** 2) / (2 * sigma_z**2)
    ly = kappa_yaw * np.cos(np.radians(YAW.centres - poses[..., 3, None]))
    lp = -((PITCH.centres - poses[..., 4, None]) ** 2) / (2 * sigma_pitch**2)
    return PoseBelief(xy=_mix(lx, logw, (2, 3), floor), z=_mix(lz, logw, (2,), floor),
                      yaw=_mix(ly, logw, (2,), floor), pitch=_mix(lp, logw, (2,), floor))
