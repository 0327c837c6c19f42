"""The one rule for a setting given over a scalar default (plugin configs, generation configs): it must have the
default's type."""

from __future__ import annotations

from typing import Any

SCALARS = (bool, int, float, str)


def same_scalar_type(default: Any, value: Any) -> bool:
    """Whether ``value`` may stand for the scalar ``default``: a bool for a bool, an int but not a bool for an int,
    an int or a float (not a bool) for a float, a string for a string. Any value stands for a default that is not
    one of :data:`SCALARS` (the owner's own validation checks those)."""
    kind = type(default)
    if kind is bool:
        return isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if kind is str:
        return isinstance(value, str)
    return True
