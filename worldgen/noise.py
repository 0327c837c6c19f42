"""Deterministic, vectorized 2D gradient noise and hashing for unbounded worlds.

Lattice gradients come from an integer hash of (ix, iy, seed), so noise is defined everywhere without a
permutation table and any region evaluates to the same values whatever the order it is built in.
"""

from __future__ import annotations

import numpy as np

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)


def hash2(ix: np.ndarray, iy: np.ndarray, seed: int | np.ndarray) -> np.ndarray:
    """64-bit hash (splitmix64 finalizer) of integer lattice coordinates and a seed (or per-element seeds)."""
    with np.errstate(over="ignore"):
        h = (np.asarray(ix, dtype=np.int64).astype(np.uint64) * _M1) ^ (
            np.asarray(iy, dtype=np.int64).astype(np.uint64) * _M3
        )
        su = np.uint64(seed & 0xFFFFFFFFFFFFFFFF) if np.ndim(seed) == 0 else np.asarray(seed, np.int64).astype(np.uint64)
        h = h ^ (su * _M2)
        h = (h ^ (h >> np.uint64(30))) * _M2
        h = (h ^ (h >> np.uint64(27))) * _M3
        return h ^ (h >> np.uint64(31))


def uniform2(ix: np.ndarray, iy: np.ndarray, seed: int | np.ndarray) -> np.ndarray:
    """Uniform floats in [0, 1) hashed from integer coordinates."""
    return (hash2(ix, iy, seed) >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def perlin(x: np.ndarray, y: np.ndarray, seed: int | np.ndarray) -> np.ndarray:
    """Gradient (Perlin) noise at float coordinates, roughly in [-1, 1], zero on lattice points. ``seed`` may
    be an array of per-element seeds (see :func:`fields`)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    ix = x0.astype(np.int64)
    iy = y0.astype(np.int64)

    lx, ly = (int(ix.min()), int(iy.min())) if ix.size else (0, 0)
    nx, ny = (int(ix.max()) - lx + 2, int(iy.max()) - ly + 2) if ix.size else (0, 0)
    if np.ndim(seed) == 0 and 0 < nx * ny <= ix.size:
        # Few lattice points under many samples (a chunk's columns): hash each lattice point once and
        # gather; the values are the same as hashing per sample, so worlds do not change.
        ang = uniform2(np.arange(lx, lx + nx)[:, None], np.arange(ly, ly + ny)[None, :], seed) * (2.0 * np.pi)
        cs, sn = np.cos(ang).ravel(), np.sin(ang).ravel()
        flat = (ix - lx) * ny + (iy - ly)

        def grad(dx: int, dy: int) -> np.ndarray:
            k = flat + (dx * ny + dy)
            return cs.take(k) * (fx - dx) + sn.take(k) * (fy - dy)
    else:
        def grad(dx: int, dy: int) -> np.ndarray:
            a = uniform2(ix + dx, iy + dy, seed) * (2.0 * np.pi)
            return np.cos(a) * (fx - dx) + np.sin(a) * (fy - dy)

    u = _fade(fx)
    v = _fade(fy)
    n00, n10, n01, n11 = grad(0, 0), grad(1, 0), grad(0, 1), grad(1, 1)
    nx0 = n00 + u * (n10 - n00)
    nx1 = n01 + u * (n11 - n01)
    return (nx0 + v * (nx1 - nx0)) * 1.4142135623730951


_STEP = {"fbm": 7919, "ridged": 104729}  # seed offsets between octaves


def _octaves(kind: str, x: np.ndarray, y: np.ndarray, seed: int, octaves: int,
             lacunarity: float = 2.0) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """The (x, y, seed) of each octave's Perlin layer of an ``fbm`` or ``ridged`` field."""
    x, y = np.asarray(x), np.asarray(y)
    out, freq = [], 1.0
    for o in range(octaves):
        out.append((x * freq, y * freq, seed + _STEP[kind] * o))
        freq *= lacunarity
    return out


def _sum_octaves(kind: str, layers: list[np.ndarray], gain: float = 0.5) -> np.ndarray:
    """Combine the octave layers: a plain fractal sum (fbm) or squared ridges (ridged), normalized."""
    total = np.zeros(layers[0].shape)
    amp, norm = 1.0, 0.0
    for layer in layers:
        if kind == "fbm":
            total += amp * layer
        else:
            r = 1.0 - np.abs(layer)
            total += amp * r * r
        norm += amp
        amp *= gain
    return total / norm


def fbm(x: np.ndarray, y: np.ndarray, seed: int, octaves: int = 4, lacunarity: float = 2.0,
        gain: float = 0.5) -> np.ndarray:
    """Fractal sum of ``octaves`` Perlin layers, normalized to roughly [-1, 1]."""
    return _sum_octaves("fbm", [perlin(*o) for o in _octaves("fbm", x, y, seed, octaves, lacunarity)], gain)


def ridged(x: np.ndarray, y: np.ndarray, seed: int, octaves: int = 4) -> np.ndarray:
    """Ridged multifractal in [0, 1]: sharp crests, for mountain ranges."""
    return _sum_octaves("ridged", [perlin(*o) for o in _octaves("ridged", x, y, seed, octaves)])


def fields(requests: list[tuple[str, np.ndarray, np.ndarray, int, int]]) -> list[np.ndarray]:
    """Several ``fbm`` / ``ridged`` fields, given as (kind, x, y, seed, octaves), from a single Perlin call
    over all their octaves. The values are bit-identical to calling the functions one by one; for a few
    scattered points this removes most of the per-call overhead."""
    inputs = [[(*np.broadcast_arrays(ox, oy), s) for ox, oy, s in _octaves(kind, x, y, seed, octaves)]
              for kind, x, y, seed, octaves in requests]
    flat = [o for req in inputs for o in req]
    layers = perlin(np.concatenate([ox.ravel() for ox, _, _ in flat]), np.concatenate([oy.ravel() for _, oy, _ in flat]),
                    np.concatenate([np.full(ox.size, s, dtype=np.int64) for ox, _, s in flat]))
    out, pos = [], 0
    for (kind, *_), req in zip(requests, inputs, strict=True):
        parts = []
        for ox, _, _ in req:
            parts.append(layers[pos:pos + ox.size].reshape(ox.shape))
            pos += ox.size
        out.append(_sum_octaves(kind, parts))
    return out
