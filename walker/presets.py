"""Named dataset presets: the one home of the dataset configurations the project uses by name (a partial
:class:`walker.config.GenConfig` dict). Model sizes have their own names, in :mod:`baselines.gqn.presets`
(a :class:`~baselines.gqn.presets.Sizes` each): ``mcloc-gen --preset`` names data, ``mcloc-train --preset``
names a network.

``paper``: the paper's dataset (6000 walks of 100 frames at 128 x 128, 1000 held out), which is
:class:`walker.config.GenConfig`'s defaults. ``tiny``: a few short walks at 32 x 32 for tests and examples.
A preset is a partial config dict; ``mcloc-gen`` merges preset < ``--config`` file < flags.
"""

from __future__ import annotations

import copy
from typing import Any

from mcloc.errors import McLocError

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "tiny": {"scenes": 4, "size": 32, "shard_size": 2, "test_fraction": 0.25, "policy": {"frames": 12},
             "prune": {"min_displacement": 3.0}, "render": {"view_distance": 24}},
}


def merge(*layers: dict[str, Any]) -> dict[str, Any]:
    """Later layers override earlier ones, key by key; nested dicts merge (a non-dict value replaces)."""
    out: dict[str, Any] = {}
    for layer in layers:
        for k, v in layer.items():
            if isinstance(v, dict) and isinstance(out.get(k), dict):
                out[k] = merge(out[k], v)
            else:
                out[k] = copy.deepcopy(v)
    return out


def preset(name: str, **over: Any) -> dict[str, Any]:
    """The preset ``name`` with ``over`` merged over it (nested dicts merge)."""
    if name not in PRESETS:
        raise McLocError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return merge(PRESETS[name], over)
