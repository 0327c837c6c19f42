"""The one check of a ``--device`` argument (the benchmark and training both take one)."""

from __future__ import annotations

from .errors import McLocError
from .values import is_digits


class DeviceError(McLocError, ValueError):
    """A device that is malformed or not on this machine."""


def check_device(device: str, error: type[McLocError] = DeviceError, here: bool = True) -> None:
    """``cpu`` or ``cuda[:N]``, with that CUDA device present unless ``here`` is false (the device is another
    machine's: a Dask worker's); raises ``error`` (one line) otherwise."""
    base, _, index = device.partition(":")
    if base not in ("cpu", "cuda") or (base == "cpu" and index) or (index and not is_digits(index)):
        raise error(f"--device must be cpu or cuda[:N], got {device!r}")
    if base == "cuda" and here:
        import torch

        if not torch.cuda.is_available():
            raise error(f"--device {device}: no CUDA device is available here")
        if index and int(index) >= torch.cuda.device_count():
            raise error(f"--device {device}: this machine has {torch.cuda.device_count()} CUDA device(s)")
