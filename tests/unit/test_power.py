"""PoWER (peghole_learner.power): update algebra, importance sampling, variance, state, a known optimum."""
from __future__ import annotations

import io
import json

import numpy as np
import pytest

from peghole_dmp.dmp import DMP
from peghole_learner.power import PoWER, PoWERConfig, reward_to_go

L, T = 8, 40
_BASIS = DMP(2, L)
PHI = _BASIS.basis_activations(_BASIS.phase(np.arange(T) * 0.02, (T - 1) * 0.02))  # (T, L)
THETA_STAR = np.array([np.sin(np.linspace(0.0, 3.0, L)), np.cos(np.linspace(0.0, 2.0, L))])
Y_STAR = PHI @ THETA_STAR.T  # the known optimal "trajectory", (T, 2)


def linear_rollout(weights, eps):
    """y_t = phi_t . (theta + eps_t) per dimension; reward exp(-|y_t - y*_t|^2 / 0.5)."""
    theta = weights + (eps if eps.ndim == 3 else eps[None])
    y = np.einsum("tl,tdl->td", PHI, np.broadcast_to(theta, (T,) + weights.shape))
    return np.exp(-np.sum((y - Y_STAR) ** 2, axis=1) / 0.5)


def noise_free_return(power):
    return reward_to_go(linear_rollout(power.weights_, np.zeros_like(power.weights_)))[0]


def train(config, iterations, seed=0, k=10, power=None):
    power = power or PoWER(np.zeros((2, L)), 0.5, config)
    rng = np.random.default_rng(seed)
    for _ in range(iterations):
        for _ in range(k):
            eps = power.sample_exploration(rng, T)
            power.add_rollout(eps, PHI, linear_rollout(power.weights_, eps))
        power.update()
    return power


# ---------------------------------------------------------------------------- reward to go
def test_reward_to_go_mean_and_hold():
    r = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(reward_to_go(r, "mean"), np.array([0.9, 0.7, 0.4]) / 3)
    np.testing.assert_allclose(reward_to_go(r, "hold", horizon=6), (np.array([0.9, 0.7, 0.4]) + 2 * 0.4) / 5)
    # One scale: a constant reward has the same return whatever the episode length.
    for n in (2, 9, 60):
        assert reward_to_go(np.full(n, 0.7))[0] == pytest.approx(0.7)
    # "hold": stopping early at a good reward beats a slow approach over the same horizon.
    fast = np.array([0.2, 0.9, 1.0])
    slow = np.array([0.2, 0.4, 0.6, 0.8, 0.9, 1.0])
    assert reward_to_go(fast, "hold", horizon=6)[0] > reward_to_go(slow, "hold", horizon=6)[0]
    with pytest.raises(ValueError, match=r"n >= 2"):
        reward_to_go(np.array([1.0]))
    with pytest.raises(ValueError, match=">= 0"):
        reward_to_go(np.array([1.0, -0.1]))
    with pytest.raises(ValueError, match="horizon"):
        reward_to_go(r, "hold", horizon=3)


# ---------------------------------------------------------------------------- update algebra
@pytest.mark.parametrize("update", ["full", "diagonal"])
def test_single_rollout_update_moves_to_its_parameters(update):
    power = PoWER(np.zeros((2, L)), 1.0, PoWERConfig(exploration="per_rollout", update=update, adapt_variance=False))
    eps = np.random.default_rng(1).normal(size=(2, L))
    power.add_rollout(eps, PHI, np.full(T, 0.5))
    power.update()
    np.testing.assert_allclose(power.weights_, eps, atol=1e-9)


def test_per_step_with_constant_noise_equals_per_rollout():
    rng = np.random.default_rng(2)
    a = PoWER(np.ones((2, L)), 0.3, PoWERConfig(exploration="per_rollout"))
    b = PoWER(np.ones((2, L)), 0.3, PoWERConfig(exploration="per_step"))
    for _ in range(12):
        eps = rng.normal(size=(2, L)) * 0.3
        rewards = rng.uniform(0.1, 1.0, T)
        a.add_rollout(eps, PHI, rewards)
        b.add_rollout(np.broadcast_to(eps, (T, 2, L)), PHI, rewards)
    a.update()
    b.update()
    np.testing.assert_allclose(b.weights_, a.weights_, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(b.variance_, a.variance_, rtol=1e-10)


def test_dimensions_are_updated_independently():
    rng = np.random.default_rng(3)
    both = PoWER(np.zeros((2, L)), [[0.5], [2.0]], PoWERConfig())
    first = PoWER(np.zeros((1, L)), 0.5, PoWERConfig())
    for _ in range(10):
        eps = both.sample_exploration(rng, T)
        rewards = rng.uniform(0.1, 1.0, T)
        both.add_rollout(eps, PHI, rewards)
        first.add_rollout(eps[:1], PHI, rewards)
    both.update()
    first.update()
    np.testing.assert_allclose(both.weights_[:1], first.weights_, rtol=1e-10, atol=1e-12)


def test_importance_sampling_uses_the_best_n_of_all_rollouts():
    power = PoWER(np.zeros((1, L)), 1.0, PoWERConfig(exploration="per_rollout", n_best=3, n_best_variance=3,
                                                     adapt_variance=False))
    for i, value in enumerate([0.5, 0.9, 0.1, 0.9, 0.7]):
        power.add_rollout(np.full((1, L), float(i)), PHI, np.full(T, value))
    # Pool keeps the 3 best, ties broken by insertion order (older first).
    assert [e.index for e in power.pool_] == [1, 3, 4]
    power.update()
    expected = (0.9 * 1 + 0.9 * 3 + 0.7 * 4) / (0.9 + 0.9 + 0.7)
    np.testing.assert_allclose(power.weights_, expected, rtol=1e-9)
    # A worse rollout changes nothing.
    before = power.weights_.copy()
    power.add_rollout(np.full((1, L), 50.0), PHI, np.full(T, 0.05))
    assert 5 not in [e.index for e in power.pool_]
    assert power.n_rollouts_ == 6
    power.update()
    np.testing.assert_allclose(power.weights_, before, atol=1e-9)


@pytest.mark.parametrize("scale, bound", [(100.0, 10.0), (1e-4, 0.1)])
def test_variance_adaptation_is_clamped(scale, bound):
    power = PoWER(np.zeros((2, L)), 0.5, PoWERConfig(exploration="per_rollout"))
    rng = np.random.default_rng(4)
    for _ in range(10):
        power.add_rollout(rng.normal(size=(2, L)) * scale, PHI, rng.uniform(0.1, 1.0, T))
    power.update()
    np.testing.assert_allclose(power.variance_, bound * 0.25)


@pytest.mark.parametrize("minimum, adapts", [(1, True), (3, True), (4, False)])
def test_variance_adapts_only_from_a_pool_of_variance_min_rollouts(minimum, adapts):
    # Three rollouts far from the mean: sigma grows to the clamp's ceiling once adaptation runs.
    power = PoWER(np.zeros((2, L)), 0.5, PoWERConfig(variance_min_rollouts=minimum))
    rng = np.random.default_rng(4)
    for _ in range(3):
        power.add_rollout(rng.normal(size=(2, L)) * 100.0, PHI, rng.uniform(0.1, 1.0, T))
    power.update()
    np.testing.assert_allclose(power.variance_, (10.0 if adapts else 1.0) * 0.25)


def test_variance_min_rollouts_beyond_the_pool_is_refused():
    with pytest.raises(ValueError, match=r"variance_min_rollouts must be at most the pool's capacity .* = 10, got 11"):
        PoWERConfig(variance_min_rollouts=11)
    with pytest.raises(ValueError, match="variance_min_rollouts must be an integer >= 1"):
        PoWERConfig(variance_min_rollouts=0)
    assert PoWERConfig.from_mapping({"variance_min_rollouts": 10}).variance_min_rollouts == 10


# ---------------------------------------------------------------------------- known optimum
def test_converges_near_the_known_optimum():
    config = PoWERConfig(exploration="per_rollout")
    start = noise_free_return(PoWER(np.zeros((2, L)), 0.5, config))
    power = train(config, 40)
    assert start < 0.25
    assert noise_free_return(power) > 0.97  # the optimum is 1, at theta = THETA_STAR
    assert np.abs(power.weights_ - THETA_STAR).max() < 0.5  # started 1.0 away
    assert np.all(power.variance_ >= 0.1 * 0.25 - 1e-15)


def test_per_step_exploration_improves_too():
    config = PoWERConfig(exploration="per_step")
    start = noise_free_return(PoWER(np.zeros((2, L)), 0.5, config))
    assert start < 0.25
    assert noise_free_return(train(config, 40)) > 0.7  # slower than per rollout (white noise averages out)


# ---------------------------------------------------------------------------- determinism, state
def test_same_generator_seed_same_result():
    a = train(PoWERConfig(exploration="per_step"), 5, seed=7)
    b = train(PoWERConfig(exploration="per_step"), 5, seed=7)
    assert np.array_equal(a.weights_, b.weights_) and np.array_equal(a.variance_, b.variance_)
    with pytest.raises(TypeError, match="Generator"):
        a.sample_exploration(np.random.RandomState(0), T)


@pytest.mark.parametrize("mode", ["per_step", "per_rollout"])
def test_state_round_trip_is_bit_exact(mode):
    config = PoWERConfig(exploration=mode)
    straight = train(config, 6, seed=5)

    first = train(config, 3, seed=5)
    meta, arrays = first.state()
    meta = json.loads(json.dumps(meta))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    buffer.seek(0)
    with np.load(buffer) as npz:
        restored = PoWER.from_state(meta, {k: npz[k] for k in npz.files})
    # Continue with the generator state the uninterrupted run would have had.
    rng = np.random.default_rng(5)
    for _ in range(3 * 10):
        restored.sample_exploration(rng, T)
    for _ in range(3):
        for _ in range(10):
            eps = restored.sample_exploration(rng, T)
            restored.add_rollout(eps, PHI, linear_rollout(restored.weights_, eps))
        restored.update()
    assert np.array_equal(restored.weights_, straight.weights_)
    assert np.array_equal(restored.variance_, straight.variance_)
    assert [e.index for e in restored.pool_] == [e.index for e in straight.pool_]


# ---------------------------------------------------------------------------- errors
def test_bad_shapes_raise_value_errors():
    power = PoWER(np.zeros((2, L)), 0.5, PoWERConfig(exploration="per_step"))
    eps = np.zeros((T, 2, L))
    with pytest.raises(ValueError, match=r"activations must have shape \(n, n_weights\) = \(40, 8\), got \(40, 7\)"):
        power.add_rollout(eps, PHI[:, :7], np.ones(T))
    with pytest.raises(ValueError, match=r"per-step exploration must have shape .* got \(2, 8\)"):
        power.add_rollout(np.zeros((2, L)), PHI, np.ones(T))
    with pytest.raises(ValueError, match=r"rewards must have shape \(n,\)"):
        power.add_rollout(eps, PHI, np.ones((T, 1)))
    with pytest.raises(ValueError, match="finite and >= 0"):
        power.add_rollout(eps, PHI, np.full(T, np.nan))
    with pytest.raises(ValueError, match="sigma0"):
        PoWER(np.zeros((2, L)), np.ones(3))
    with pytest.raises(ValueError, match="weights must have shape"):
        PoWER(np.zeros(L), 0.5)
    with pytest.raises(ValueError, match="unknown PoWER settings"):
        PoWERConfig.from_mapping({"n_bset": 3})
    with pytest.raises(ValueError, match="exploration"):
        PoWERConfig(exploration="sometimes")
    # An empty pool is a no-op update, not a crash.
    assert power.update()["skipped"] is True
