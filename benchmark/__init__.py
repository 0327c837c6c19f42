"""mcloc benchmark: the localization protocol, the plugin API and registry, metrics and reports.

>>> from benchmark import DiscriminativeLocalizer, PoseBelief, check_localizer
"""

from .api import DiscriminativeLocalizer, GenerativeLocalizer, Localizer, LocalizerError
from .belief import BeliefError, PoseBelief
from .checker import check_localizer
from .episodes import PROTOCOL, EpisodeBatch
from .grids import GRIDS, PITCH, YAW, X, Y, Z

__all__ = ["GRIDS", "PITCH", "PROTOCOL", "YAW", "BeliefError", "DiscriminativeLocalizer", "EpisodeBatch",
           "GenerativeLocalizer", "Localizer", "LocalizerError", "PoseBelief", "X", "Y", "Z", "check_localizer"]
