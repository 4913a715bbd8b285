"""The result of one static solve: the predicted shape and loads of the manipulator."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Shape:
    """Predicted configuration, in the base frame ``scan_base`` (SI units).

    Frame convention: z along the straight manipulator, x the direction cable a bends it,
    y out of the bending plane. Joint angles are rotations about +y (positive bends toward +x).
    """

    joint_angles_rad: np.ndarray      # (n,) bending angle of each joint
    joint_offsets_m: np.ndarray       # (n, 2) output-link centre shift (lateral x, axial z)
    frames: np.ndarray                # (n + 1, 4, 4): base top, then the top of each disk
    segment_tensions_n: np.ndarray    # (2, n_segments) tension of cables a and b per segment
    peak_strain: np.ndarray           # (n,) peak beam strain of each joint (bending + axial)
    cable_lengths_m: np.ndarray       # (2,) path length of cables a and b, base exit to anchor
    converged: bool = True
    iterations: int = 0
    residual: float = 0.0             # max equilibrium residual / tolerance
    solver_state: Any = field(default=None, repr=False, compare=False)  # for warm starts

    @property
    def positions_m(self) -> np.ndarray:
        """(n + 1, 3) centre of the base top and of each disk's top face."""
        return self.frames[:, :3, 3]

    @property
    def tip_position_m(self) -> np.ndarray:
        """(3,) centre of the tip disk's top face."""
        return self.frames[-1, :3, 3].copy()

    @property
    def bending_angle_rad(self) -> float:
        """Total bending: the tip's rotation about y (the sum of the joint angles)."""
        return float(np.sum(self.joint_angles_rad))

    @property
    def max_peak_strain(self) -> float:
        return float(np.max(self.peak_strain)) if self.peak_strain.size else 0.0
