"""Clustering of initial reactions and per-cluster DMP fitting."""
from __future__ import annotations

import numpy as np
import pytest

from peghole_learner.imitation import DIRECTIONS_DEG, cluster_initial_reactions, fit_skill_dmp


def _reactions(rng, n_per=12, spread=0.3):
    # Four directions differ by 1-3 N and 0.2-0.7 N m in [Fx, Fy, Mx, My] (simulation notes).
    centres = {d: np.array([2 * np.cos(np.radians(d)), 2 * np.sin(np.radians(d)), 10.0,
                            0.4 * np.sin(np.radians(d)), -0.4 * np.cos(np.radians(d)), 0.0]) for d in DIRECTIONS_DEG}
    X, y = [], []
    for d, c in centres.items():
        X.append(c + rng.normal(0, spread, (n_per, 6)) * [1, 1, 1, 0.1, 0.1, 0.01])
        y += [d] * n_per
    return np.vstack(X), np.array(y)


def test_kmeans_recovers_the_four_directions_without_being_told():
    X, y = _reactions(np.random.default_rng(0))
    c = cluster_initial_reactions(X, seed=0, true_directions=y)
    assert c.purity >= 0.95
    assert sorted(c.cluster_direction_.values()) == sorted(DIRECTIONS_DEG)


def test_clustering_is_reproducible_and_purity_drops_on_noise():
    X, y = _reactions(np.random.default_rng(1))
    a = cluster_initial_reactions(X, seed=3, true_directions=y)
    b = cluster_initial_reactions(X, seed=3, true_directions=y)
    assert np.array_equal(a.labels_, b.labels_)
    Xn, yn = _reactions(np.random.default_rng(1), spread=20.0)
    assert cluster_initial_reactions(Xn, seed=3, true_directions=yn).purity < 0.8


def test_bad_reactions_are_refused():
    with pytest.raises(ValueError, match="shape"):
        cluster_initial_reactions(np.zeros((3, 6)))
    X = np.zeros((8, 6))
    X[2, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        cluster_initial_reactions(X)


def test_dmp_reproduces_the_cluster_average_within_one_percent():
    rng = np.random.default_rng(2)
    t = np.linspace(0, 1, 70)
    # A tilt and return, starting and ending at rest as a demonstrated motion does.
    base = np.stack([0.17 * np.sin(np.pi * t) ** 2, -0.05 * (3 * t**2 - 2 * t**3),
                     0.02 * np.sin(np.pi * t) ** 2 * np.cos(np.pi * t)], axis=1)
    # Rotations come from joint encoders: sub-milliradian noise.
    demos = [base + rng.normal(0, 0.0003, base.shape) for _ in range(6)]
    dmp, avg, err = fit_skill_dmp(demos)
    assert avg.shape == base.shape
    assert err["max_relative_rmse"] < 0.01
