"""The compute precision of the learned models, chosen per machine.

bf16 autocast pays off only where the hardware computes bf16 natively: a CUDA device, or an x86 CPU with AMX
(``amx_bf16``) or AVX-512 BF16 (``avx512_bf16``). Elsewhere (an AVX2-only EPYC, say) PyTorch emulates it and
bf16 runs about 3-4x slower than fp32 (docs/models.md), so ``auto`` picks fp32 there. ``fp64`` exists for
checks that must hold by construction (the DDP test), not for speed.
"""

from __future__ import annotations

import functools
from pathlib import Path

CHOICES = ("auto", "bf16", "fp32", "fp64")
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


CPUINFO = Path("/proc/cpuinfo")


def _cpuinfo(key: str) -> str | None:
    """The value of the first ``key`` line of /proc/cpuinfo, the key matched whole ("model" is not "model
    name"); None where it or the file is absent."""
    try:
        text = CPUINFO.read_text()
    except OSError:
        return None
    for line in text.splitlines():
        name, sep, value = line.partition(":")
        if sep and name.strip() == key:
            return value.strip()
    return None


@functools.cache
def cpu_flags() -> frozenset[str]:
    """The CPU feature flags Linux reports (empty where /proc/cpuinfo is absent)."""
    return frozenset((_cpuinfo("flags") or "").split())


def cpu_model() -> str:
    """The CPU every speed figure names: its model name with its family and model numbers, since Linux names
    CPUs of several generations alike ("AMD EPYC" for a first-generation EPYC, family 23 model 1, and for later
    ones, which compute the same work at different speeds); the platform's processor or machine where there is
    no /proc/cpuinfo."""
    import platform

    name = _cpuinfo("model name")
    if not name:
        return platform.processor() or platform.machine()
    family, model = _cpuinfo("cpu family"), _cpuinfo("model")
    return f"{name} (family {family}, model {model})" if family and model else name


def native_bf16(device: str = "cpu") -> bool:
    """Whether ``device`` computes bf16 natively (CUDA, or a CPU with AMX or AVX-512 BF16)."""
    if device.split(":")[0] == "cuda":
        return True
    return any(f in cpu_flags() for f in NATIVE_BF16_FLAGS)


def resolve(precision: str, device: str = "cpu") -> str:
    """``auto`` -> ``bf16`` where :func:`native_bf16`, else ``fp32``; a named precision is returned as given.
    Raises ValueError for anything outside :data:`CHOICES`."""
    if precision not in CHOICES:
        raise ValueError(f"precision must be one of {', '.join(CHOICES)}, got {precision!r}")
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return precision
