"""The project's shared rules for values given on the command line or over a default: a setting given over a
scalar default (plugin configs, generation configs) must have the default's type; an integer written as text is
ASCII digits; a list of context sizes is comma-separated positive, distinct integers."""

from __future__ import annotations

from collections.abc import Sequence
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


def is_digits(text: str) -> bool:
    """Whether ``text`` is a non-empty run of the ASCII digits 0-9, the integers ``int()`` reads as written.
    ``str.isdigit`` alone also passes "²" (which ``int()`` refuses) and "٣" (which it reads as 3)."""
    return text.isascii() and text.isdigit()


def is_context_size(text: Any) -> bool:
    """Whether ``text`` names a context size: a string of ASCII digits, read as an integer > 0 (a key of a table
    fitted per context size, {"5": ..., "10": ...}, or an item of a ``--contexts`` list)."""
    return isinstance(text, str) and is_digits(text) and int(text) > 0


def context_sizes(text: str, flag: str = "--contexts") -> tuple[int, ...]:
    """The context sizes in ``text`` ("5,10,20"): comma-separated positive integers, none twice; a ValueError
    naming ``flag`` and what is wrong otherwise."""
    items = [x.strip() for x in text.split(",")]
    if not all(is_context_size(x) for x in items):
        raise ValueError(f"{flag} must be comma-separated positive integers with none left empty, got {text!r}")
    return check_context_sizes([int(x) for x in items], flag)


def check_context_sizes(ks: Sequence[int], flag: str = "--contexts") -> tuple[int, ...]:
    """``ks`` as a tuple if it is one or more positive, distinct context sizes; a ValueError naming ``flag``
    and what is wrong otherwise."""
    text = ",".join(map(str, ks))
    if not ks or any(k < 1 for k in ks):
        raise ValueError(f"{flag} must be positive integers, got {text}")
    if len(set(ks)) != len(ks):
        raise ValueError(f"{flag} names a context size twice: {text}")
    return tuple(ks)
