"""Vision stand-in: the hole pose estimate carries the paper's error (5-10 mm, 2-3 degrees)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VisionError:
    """Error of the camera's hole estimate, as in the paper's experiments.

    The position error has a uniformly drawn magnitude in [pos_min_mm, pos_max_mm] in a
    uniformly random horizontal direction; the yaw error a magnitude in [yaw_min_deg,
    yaw_max_deg] with a random sign. The plate lies flat on the table, so height and tilt are
    known. ``enabled=False`` gives the true pose.
    """

    enabled: bool = True
    pos_min_mm: float = 5.0
    pos_max_mm: float = 10.0
    yaw_min_deg: float = 2.0
    yaw_max_deg: float = 3.0

    def __post_init__(self):
        if not (0 <= self.pos_min_mm <= self.pos_max_mm) or not (0 <= self.yaw_min_deg <= self.yaw_max_deg):
            raise ValueError(f"VisionError ranges must satisfy 0 <= min <= max, got {self}")


def estimate_hole_pose(true_pos: np.ndarray, true_yaw: float, error: VisionError, rng: np.random.Generator):
    """Return (estimated position (3,), estimated yaw) for a true hole pose.

    Draws are made even when the error is disabled, so enabling it does not shift the rest of
    an episode's random stream.
    """
    mag = rng.uniform(error.pos_min_mm, error.pos_max_mm) * 1e-3
    ang = rng.uniform(-np.pi, np.pi)
    yaw_err = np.radians(rng.uniform(error.yaw_min_deg, error.yaw_max_deg)) * rng.choice([-1.0, 1.0])
    if not error.enabled:
        return np.asarray(true_pos, dtype=float).copy(), float(true_yaw)
    est = np.asarray(true_pos, dtype=float) + mag * np.array([np.cos(ang), np.sin(ang), 0.0])
    return est, float(true_yaw + yaw_err)
