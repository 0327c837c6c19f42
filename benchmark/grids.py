"""The paper's pose grids (appendix B): one source of truth for cells, centres and lookups.

x, y: 100 x 100 cells of 0.02 over [-1, 1]^2 (normalized units); z: 100 cells of 0.02 over [-1, 1];
yaw: 360 cells of 1 degree over [-180, 180); pitch: 50 cells of 1 degree over [-20, 30].
Cell ``k`` of a grid with lower bound ``lo`` and width ``w`` covers [lo + k w, lo + (k + 1) w); values
outside a linear grid fall in its first or last cell (clipped), yaw wraps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worldgen.pose import PITCH_RANGE, wrap_yaw


@dataclass(frozen=True)
class Grid:
    name: str
    lo: float
    hi: float
    n: int
    periodic: bool = False
    unit: str = ""

    @property
    def width(self) -> float:
        return (self.hi - self.lo) / self.n

    @property
    def centres(self) -> np.ndarray:
        return self.lo + (np.arange(self.n) + 0.5) * self.width

    def index(self, v: np.ndarray | float) -> np.ndarray:
        """Cell index of values (clipped into the grid, or wrapped for yaw)."""
        v = np.asarray(v, dtype=np.float64)
        if self.periodic:
            v = (v - self.lo) % (self.hi - self.lo) + self.lo
        k = np.floor((v - self.lo) / self.width).astype(np.int64)
        return np.clip(k, 0, self.n - 1) if not self.periodic else k % self.n

    def inside(self, v: np.ndarray | float) -> np.ndarray:
        v = np.asarray(v, dtype=np.float64)
        return np.ones(v.shape, bool) if self.periodic else (v >= self.lo) & (v < self.hi)


X = Grid("x", -1.0, 1.0, 100, unit="normalized")
Y = Grid("y", -1.0, 1.0, 100, unit="normalized")
Z = Grid("z", -1.0, 1.0, 100, unit="normalized")
YAW = Grid("yaw", -180.0, 180.0, 360, periodic=True, unit="degrees")
PITCH = Grid("pitch", PITCH_RANGE[0], PITCH_RANGE[1], 50, unit="degrees")  # the paper's range, worldgen's
GRIDS = {"x": X, "y": Y, "z": Z, "yaw": YAW, "pitch": PITCH}


def wrap_degrees(d: np.ndarray | float) -> np.ndarray:
    """Angle differences wrapped into [-180, 180) (``worldgen.pose.wrap_yaw``, the one definition), as arrays."""
    return np.asarray(wrap_yaw(np.asarray(d, dtype=np.float64)))
