"""Time alignment and averaging of demonstrations before a DMP is fitted.

The paper fits a skill's DMP to "the average path of several demonstrations" (Section 2.1).
Demonstrations of one skill differ in duration, so they are first brought to a common
number of samples by *linear time normalisation*: each demonstration is mapped onto the
normalised time u in [0, 1] (u = k / (n_k - 1)) and linearly resampled at the same n
points, then averaged sample by sample.

Why linear and not dynamic time warping (DTW): the demonstrations of one skill cluster are
guided motions of the same shape at roughly uniform speed differences (the human is slower
or faster as a whole), which a uniform time scaling captures; DTW would additionally warp
within a demonstration, which matters only when the phases of the motion occur at different
relative times, and it can produce a mean with artificial plateaus. If such demonstrations
ever appear, warp first and pass the warped arrays here.

Orientations: average rotation vectors relative to each demonstration's own start (see
:mod:`peghole_dmp.rotations`); for the spread of a skill cluster (a few degrees) the
arithmetic mean of these vectors is within second order of the rotation mean.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["resample", "align_demonstrations", "average_demonstrations"]


def _check_trajectory(trajectory, name: str) -> np.ndarray:
    array = np.asarray(trajectory, dtype=float)
    if array.ndim == 1:
        array = array[:, np.newaxis]
    if array.ndim != 2:
        raise ValueError(f"{name} must have shape (n_samples, n_dims), got {array.shape}")
    if array.shape[0] < 2:
        raise ValueError(f"{name} needs at least 2 samples, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return array


def resample(trajectory, n_samples: int) -> np.ndarray:
    """Linearly resample a trajectory to ``n_samples`` on normalised time [0, 1].

    Parameters
    ----------
    trajectory : array-like, shape (n_in, n_dims) or (n_in,)
        Uniformly sampled trajectory.
    n_samples : int
        Number of output samples (>= 2). First and last samples are preserved exactly.

    Returns
    -------
    resampled : ndarray, shape (n_samples, n_dims)
    """
    array = _check_trajectory(trajectory, "trajectory")
    if int(n_samples) != n_samples or n_samples < 2:
        raise ValueError(f"n_samples must be an integer >= 2, got {n_samples!r}")
    n_samples = int(n_samples)
    source_time = np.linspace(0.0, 1.0, array.shape[0])
    target_time = np.linspace(0.0, 1.0, n_samples)
    return np.stack(
        [np.interp(target_time, source_time, array[:, d]) for d in range(array.shape[1])], axis=1
    )


def align_demonstrations(demonstrations: Sequence, n_samples: int | None = None) -> np.ndarray:
    """Bring demonstrations of different durations to a common number of samples.

    Parameters
    ----------
    demonstrations : sequence of array-like, each shape (n_m, n_dims)
        M demonstrations, same n_dims, any lengths (>= 2 samples each).
    n_samples : int, optional
        Common length; default the rounded mean length, so the average keeps the typical
        duration of the demonstrations (the DMP's length T then follows from it).

    Returns
    -------
    aligned : ndarray, shape (M, n_samples, n_dims)
    """
    if isinstance(demonstrations, np.ndarray) and demonstrations.ndim == 2:
        demonstrations = [demonstrations]
    demos = [_check_trajectory(d, f"demonstrations[{i}]") for i, d in enumerate(demonstrations)]
    if not demos:
        raise ValueError("demonstrations is empty: need at least one (n_samples, n_dims) array")
    n_dims = demos[0].shape[1]
    for i, d in enumerate(demos):
        if d.shape[1] != n_dims:
            raise ValueError(
                f"demonstrations[{i}] has shape {d.shape}, expected n_dims={n_dims} "
                f"like demonstrations[0] {demos[0].shape}"
            )
    if n_samples is None:
        n_samples = int(round(np.mean([d.shape[0] for d in demos])))
    return np.stack([resample(d, n_samples) for d in demos])


def average_demonstrations(demonstrations: Sequence, n_samples: int | None = None) -> np.ndarray:
    """Time-aligned average of demonstrations (the path a skill's DMP is fitted to).

    Parameters
    ----------
    demonstrations : sequence of array-like, each shape (n_m, n_dims)
    n_samples : int, optional
        Common length, default the rounded mean length.

    Returns
    -------
    mean_trajectory : ndarray, shape (n_samples, n_dims)
    """
    return align_demonstrations(demonstrations, n_samples).mean(axis=0)
