"""Imitation learning (paper Section 2.1 and 3.2): cluster demonstrations by their initial
reaction, average each cluster, fit DMPs.

The paper clusters the reaction force/moment at the initial contact of about 50 demonstrations
with k-means into the four peg directions (30, 120, 210, 300 degrees), then learns one "hole
search" and one "peg insertion" skill per cluster. k-means is scikit-learn's (seeded); the
features are standardised first because forces (N) and moments (N m) differ by an order of
magnitude.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.cluster import KMeans

from peghole_dmp.alignment import average_demonstrations
from peghole_dmp.dmp import DMP

DIRECTIONS_DEG = (30.0, 120.0, 210.0, 300.0)


@dataclass
class Clustering:
    """k-means of initial reactions.

    Attributes
    ----------
    labels_ : ndarray of int, shape (n_demos,)
        Cluster of each demonstration.
    cluster_direction_ : dict
        Majority true direction of each cluster (for naming and reporting only: k-means is not
        told the directions).
    purity : float
        Fraction of demonstrations whose cluster's majority direction is their own.
    centres_ : ndarray, shape (n_clusters, n_features)
        Cluster centres in the original units.
    """

    labels_: np.ndarray
    cluster_direction_: dict
    purity: float
    centres_: np.ndarray


def cluster_initial_reactions(reactions: np.ndarray, n_clusters: int = 4, seed: int = 0,
                              true_directions: np.ndarray | None = None) -> Clustering:
    """Cluster initial-contact reactions (k-means, standardised features).

    Parameters
    ----------
    reactions : ndarray, shape (n_demos, n_features)
        The reaction force/moment at the initial contact of each demonstration.
    n_clusters : int
        Number of clusters (the paper's four directions).
    seed : int
        k-means random_state.
    true_directions : ndarray, shape (n_demos,), optional
        The staged directions, used only to name clusters and to report purity.
    """
    X = np.asarray(reactions, dtype=float)
    if X.ndim != 2 or X.shape[0] < n_clusters:
        raise ValueError(f"reactions must have shape (n_demos >= {n_clusters}, n_features), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("reactions contain non-finite values")
    mean, scale = X.mean(axis=0), X.std(axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    km = KMeans(n_clusters=n_clusters, n_init=10, random_state=seed).fit((X - mean) / scale)
    labels = km.labels_.astype(int)
    names, purity = {}, float("nan")
    if true_directions is not None:
        truth = np.asarray(true_directions)
        if truth.shape != (X.shape[0],):
            raise ValueError(f"true_directions must have shape ({X.shape[0]},), got {truth.shape}")
        correct = 0
        for k in range(n_clusters):
            members = truth[labels == k]
            values, counts = np.unique(members, return_counts=True)
            names[k] = float(values[np.argmax(counts)]) if len(values) else None
            correct += int(counts.max()) if len(counts) else 0
        purity = correct / len(truth)
    return Clustering(labels, names, purity, km.cluster_centers_ * scale + mean)


#: Cut-off (Hz) of the zero-phase low-pass applied to a cluster's average before the DMP fit.
#: The DMP is the skill's intent; the force trace also carries contact chatter (stick-slip on
#: the rim, the 0.15 N sensor noise) far above what 30 basis functions over a few seconds
#: resolve (about 2.5 Hz). Rotations are unaffected (they are smooth already).
SMOOTHING_HZ = 2.0


#: DMP basis functions per dimension, per skill type. A hole search is a smooth tilt (30 fit
#: its average to 0.04-0.18 % of the range); an insertion's force profile over 8-14 s has
#: features down to the 2 Hz smoothing (the two-point contact, the turn upright), and 30
#: Gaussians leave 2.3-3.0 % RMSE on its force axes. Measured on 48 demonstrations (seed 3),
#: worst axis per direction: 30 -> 2.3-3.0 %, 50 -> 1.0-1.3 %, 80 -> 0.5-0.6 %, 120 -> 0.3 %.
N_WEIGHTS = {"hole_search": 30, "peg_insertion": 80}


def smooth_trajectory(trajectory: np.ndarray, cutoff_hz: float = SMOOTHING_HZ, dt: float = 0.02) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass of a (T, n_dims) trajectory (no lag)."""
    from scipy.signal import butter, filtfilt

    trajectory = np.asarray(trajectory, dtype=float)
    if trajectory.ndim != 2:
        raise ValueError(f"trajectory must have shape (T, n_dims), got {trajectory.shape}")
    nyquist = 0.5 / dt
    if not 0.0 < cutoff_hz < nyquist:
        raise ValueError(f"cutoff_hz must be in (0, {nyquist}), got {cutoff_hz}")
    b, a = butter(2, cutoff_hz / nyquist)
    pad = min(3 * max(len(a), len(b)), trajectory.shape[0] - 1)
    return filtfilt(b, a, trajectory, axis=0, padlen=pad)


def fit_skill_dmp(trajectories: list[np.ndarray], n_weights: int = 30, dt: float = 0.02,
                  smoothing_hz: float | None = SMOOTHING_HZ) -> tuple[DMP, np.ndarray, dict]:
    """Fit a DMP to the time-aligned average of a cluster's trajectories.

    Parameters
    ----------
    trajectories : list of ndarray, each shape (T_i, n_dims)
    n_weights : int
    dt : float
    smoothing_hz : float or None
        Low-pass of the average before fitting (:data:`SMOOTHING_HZ`); None fits it raw.

    Returns
    -------
    dmp : DMP
    average : ndarray, shape (T, n_dims)
        The averaged demonstration (smoothed when ``smoothing_hz`` is set).
    error : dict
        :meth:`DMP.reproduction_error` against ``average`` (relative RMSE per axis, max) and
        ``raw_relative_rmse`` / ``raw_max_relative_rmse`` against the unsmoothed average.
    """
    if not trajectories:
        raise ValueError("no trajectories to fit")
    raw = average_demonstrations(trajectories)
    average = raw if smoothing_hz is None else smooth_trajectory(raw, smoothing_hz, dt)
    dmp = DMP(n_dims=average.shape[1], n_weights=n_weights, dt=dt).fit(average)
    error = dmp.reproduction_error(average)
    raw_error = dmp.reproduction_error(raw)
    error["raw_relative_rmse"] = raw_error["relative_rmse"]
    error["raw_max_relative_rmse"] = raw_error["max_relative_rmse"]
    return dmp, average, error
