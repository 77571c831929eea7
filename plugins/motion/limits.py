"""A robot's joint limits, as the timing needs them (numpy only: the robot models import it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Limits:
    """Joint limits per joint: velocity (rad/s, or m/s for a prismatic joint), acceleration (/s²)
    and jerk (/s³)."""

    velocity: NDArray[np.float64]
    acceleration: NDArray[np.float64]
    jerk: NDArray[np.float64]

    def scaled(self, margin: float) -> Limits:
        """``margin`` of every limit."""
        return Limits(margin * self.velocity, margin * self.acceleration, margin * self.jerk)
