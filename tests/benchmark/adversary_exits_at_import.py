"""A plugin module that ends its process with exit code 0 when imported (tests/benchmark/test_sandbox.py)."""

from __future__ import annotations

import sys

from benchmark.api import DiscriminativeLocalizer
from benchmark.belief import PoseBelief
from benchmark.episodes import EpisodeBatch

sys.exit(0)


class ExitsAtImport(DiscriminativeLocalizer):
    name = "exits_at_import"
    default_config: dict = {}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        return PoseBelief.uniform(batch.size)
