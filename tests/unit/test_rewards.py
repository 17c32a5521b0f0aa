"""Rewards of eq. 7-9 (peghole_learner.rewards): values, bounds, positivity, shape errors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from peghole_learner.rewards import (
    DEFAULT_MAX_EXPONENT,
    HoleSearchReward,
    InsertionReward,
    bounded_inverse_distance,
    exponential_reward,
    general_reward,
    hole_search_reward,
    insertion_reward,
)
from peghole_learner.self_learning import load_learning_config

RNG = np.random.default_rng(0)


def test_hole_search_matches_eq8_by_hand():
    F = np.array([[1.0, -2.0, 3.0], [0.0, 0.0, 0.0]])
    M = np.array([[0.1, 0.2, -0.3], [0.0, 0.0, 0.0]])
    R = np.array([[0.05, -0.02, 0.0], [0.1, 0.1, 0.1]])
    r = hole_search_reward(F, M, R, alpha=0.1, beta=1.0, gamma=0.01, rotation_floor=0.01)
    inv0 = 1 / (0.05 + 0.01) + 1 / (0.02 + 0.01) + 1 / (0.0 + 0.01)
    inv1 = 3 / (0.1 + 0.01)
    expected = np.exp(-np.array([0.1 * 6 + 1.0 * 0.6 + 0.01 * inv0, 0.01 * inv1]))
    np.testing.assert_allclose(r, expected, rtol=1e-12)
    assert r.shape == (2,)


def test_insertion_matches_eq9_and_per_axis_weights_drop_fz():
    F = np.array([[1.0, 2.0, 30.0]])
    M = np.array([[0.0, 0.1, 0.0]])
    z = np.array([0.02])
    r = insertion_reward(F, M, z, alpha=[0.5, 0.5, 0.0], beta=2.0, gamma=10.0, z_target=0.0)
    np.testing.assert_allclose(r, np.exp(-(0.5 * 3 + 2.0 * 0.1 + 10.0 * 0.02)), rtol=1e-12)
    # F_z does not matter with a zero weight on z (eq. 9 uses F_{x,y}).
    F2 = F.copy()
    F2[0, 2] = -500.0
    assert insertion_reward(F2, M, z, alpha=[0.5, 0.5, 0.0], beta=2.0, gamma=10.0)[0] == r[0]


def test_general_reward_eq7_and_targets_from_caller():
    x = np.array([[1.0, 2.0], [1.5, 2.5]])
    y = np.array([0.2, 0.4])
    r = general_reward(x, [1.0, 2.0], [1.0, 2.0], y=y, y_start=0.0, beta=0.1, inverse_floor=0.1)
    expected = np.exp(-np.array([0.0 + 0.1 / 0.3, 0.5 + 2 * 0.5 + 0.1 / 0.5]))
    np.testing.assert_allclose(r, expected, rtol=1e-12)
    with pytest.raises(ValueError, match="y_start"):
        general_reward(x, 0.0, 1.0, y=y)


def test_inverse_term_is_bounded_at_the_start_and_close_to_paper_far_from_it():
    # At the start R(t) = R^s exactly: the paper's 1/|R^s - R| is infinite; ours is 1/floor.
    start = np.array([0.1, -0.2, 0.3])
    inv = bounded_inverse_distance(np.tile(start, (4, 1)), start, floor=0.01)
    np.testing.assert_allclose(inv, 100.0)
    d = RNG.uniform(0.0, 1.0, (200, 3))
    inv = bounded_inverse_distance(start + d, start, floor=0.01)
    assert np.all(inv <= 100.0) and np.all(inv > 0.0)
    # Decreasing in the distance; within relative delta/|d| of 1/|d| far from the start.
    order = np.argsort(d[:, 0])
    assert np.all(np.diff(inv[order, 0]) <= 0.0)
    far = d[:, 0] > 0.5
    np.testing.assert_allclose(inv[far, 0], 1 / d[far, 0], rtol=0.021)
    # So the reward at the start configuration is finite and positive, not exp(-inf) = 0.
    r = hole_search_reward(np.zeros((1, 3)), np.zeros((1, 3)), start[None], rotation_start=start,
                           alpha=1.0, beta=1.0, gamma=0.001, rotation_floor=0.01)
    assert r[0] == pytest.approx(math.exp(-0.3))


def test_rewards_are_strictly_positive_finite_and_at_most_one():
    n = 500
    F = RNG.normal(0, 1e4, (n, 3))  # absurd force spikes: exp(-alpha * 3e4) would underflow to 0
    M = RNG.normal(0, 1e3, (n, 3))
    R = RNG.normal(0, 1e-4, (n, 3))  # near the start: huge inverse terms
    r = hole_search_reward(F, M, R, alpha=1.0, beta=1.0, gamma=1.0, rotation_floor=1e-3)
    assert np.all(np.isfinite(r)) and np.all(r > 0.0) and np.all(r <= 1.0)
    assert r.min() == pytest.approx(math.exp(-DEFAULT_MAX_EXPONENT))
    z = RNG.normal(0, 10.0, n)
    r = insertion_reward(F, M, z, alpha=1.0, beta=1.0, gamma=100.0)
    assert np.all(r > 0.0) and np.all(r <= 1.0)
    # At the targets with no inverse term the reward is exactly 1.
    assert insertion_reward(np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), alpha=1, beta=1, gamma=1)[0] == 1.0
    assert np.all(exponential_reward(np.array([0.0, 10.0, np.inf]), 20.0) >= math.exp(-20.0))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(forces=np.zeros((5, 2))), r"forces must have shape \(n, 3\).*\(5, 2\)"),
        (dict(moments=np.zeros(5)), r"moments must have shape \(n, 3\).*\(5,\)"),
        (dict(rotations=np.zeros((4, 3))), "disagree in length"),
        (dict(forces=np.full((5, 3), np.nan)), "forces contains non-finite"),
        (dict(alpha=[1.0, 2.0]), r"alpha must be a scalar or have shape \(3,\), got \(2,\)"),
        (dict(gamma=-1.0), "gamma must be >= 0"),
        (dict(rotation_floor=0.0), "floor must be a positive"),
        (dict(rotation_start=np.zeros((3, 1))), r"rotations start must be a scalar or have shape \(3,\)"),
    ],
)
def test_hole_search_rejects_bad_inputs(kwargs, match):
    args = dict(forces=np.zeros((5, 3)), moments=np.zeros((5, 3)), rotations=np.ones((5, 3)),
                alpha=1.0, beta=1.0, gamma=1.0, rotation_floor=0.01)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        hole_search_reward(args.pop("forces"), args.pop("moments"), args.pop("rotations"), **args)


def test_insertion_rejects_bad_z_shape():
    with pytest.raises(ValueError, match=r"z must have shape \(n, 1\).*\(5, 2\)"):
        insertion_reward(np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((5, 2)), alpha=1, beta=1, gamma=1)


def test_configured_rewards_from_learning_yaml():
    doc = load_learning_config()
    search = HoleSearchReward.from_config(doc["rewards"]["hole_search"], rotation_start=[0.0, 0.01, 0.0])
    insert = InsertionReward.from_config(doc["rewards"]["peg_insertion"], z_target=-0.01)
    n = 7
    r_s = search(RNG.normal(0, 5, (n, 3)), RNG.normal(0, 0.5, (n, 3)), RNG.normal(0, 0.05, (n, 3)))
    r_i = insert(RNG.normal(0, 5, (n, 3)), RNG.normal(0, 0.5, (n, 3)), RNG.normal(0, 0.01, n))
    for r in (r_s, r_i):
        assert r.shape == (n,) and np.all(r > 0.0) and np.all(r <= 1.0)
    # The default file encodes eq. 9's F_{x,y}.
    assert insert.alpha[2] == 0.0
    with pytest.raises(ValueError, match="alpha"):
        HoleSearchReward(alpha=(1.0, 2.0))
