"""Values fitted per context size, read at any k: the generative plugins' likelihood temperature and the MAP
rows' pose prior. One rule for both: log-linear in log k between the fitted sizes, the nearest one's outside."""

from __future__ import annotations

import numpy as np


def at_k(fitted: dict[str, float], k: int) -> float:
    """``fitted`` ({"5": v5, "10": v10, ...}, positive values) at ``k`` context images."""
    ks = sorted(fitted, key=int)
    logk = np.log([int(x) for x in ks])
    return float(np.exp(np.interp(np.log(k), logk, np.log([fitted[x] for x in ks]))))
