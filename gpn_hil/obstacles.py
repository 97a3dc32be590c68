"""Box obstacles in the world frame, shared by the emulator, the planner and the experiments."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BoxObstacle:
    """An axis-aligned box standing in the world.

    Attributes:
        name: identifies the box in contact reports.
        center: (3,) box centre, m.
        half_extents: (3,) half sizes along x, y, z, m, all positive.
    """

    name: str
    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]

    def __post_init__(self) -> None:
        center = np.asarray(self.center, float)
        half = np.asarray(self.half_extents, float)
        if center.shape != (3,) or half.shape != (3,):
            raise ValueError(f"obstacle {self.name!r}: center and half_extents need 3 numbers each")
        if not (np.isfinite(center).all() and np.isfinite(half).all()):
            raise ValueError(f"obstacle {self.name!r}: center and half_extents must be finite")
        if (half <= 0).any():
            raise ValueError(f"obstacle {self.name!r}: half_extents must be positive, got {half}")
