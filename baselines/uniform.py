"""``uniform``: flat maps over every grid; the floor any useful localizer must beat."""

from __future__ import annotations

from benchmark.api import DiscriminativeLocalizer
from benchmark.belief import PoseBelief
from benchmark.episodes import EpisodeBatch


class Uniform(DiscriminativeLocalizer):
    name = "uniform"
    default_config: dict = {}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        return PoseBelief.uniform(batch.size)
